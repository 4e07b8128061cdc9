"""The suite runner's throughput: one training process on T threads against T one-thread
processes side by side on the same cores (what running T seeds at once would give).

    python tools/analysis_tools/profile_threads.py [CONFIG] [--data-root data/synthrooms_v2]
        [--threads 2] [--batches 4] [--out FILE.json] [--work-dir DIR]

Runs ``profile_train_iter.py`` first alone with ``--threads T``, then T copies with
``--threads 1`` started together, and compares iterations per second: 1 / s_T against
sum_i 1 / s_i. The one-thread copies share the cores only while all of them are in their timed
loop; they start together and do the same work, so their loops overlap almost whole. Data
loading is outside both figures (the profiler times it apart). Run it on a quiet machine.
"""
import argparse
import json
import os
import os.path as osp
import shlex
import subprocess
import sys

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))
PROFILE = osp.join(ROOT, 'tools/analysis_tools/profile_train_iter.py')


def _last_json(out: str, what: str) -> dict:
    for line in reversed(out.strip().splitlines()):
        if line.startswith('{'):
            return json.loads(line)
    raise SystemExit(f'[profile_threads] {what} printed no JSON line:\n{out[-2000:]}')


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument('config', nargs='?', default='configs/mvsdet/mvsdet_tiny_synthrooms.py')
    p.add_argument('--data-root', default=osp.join(ROOT, 'data/synthrooms_v2'))
    p.add_argument('--threads', type=int, default=2)
    p.add_argument('--batches', type=int, default=4)
    p.add_argument('--work-dir', default=osp.join(ROOT, 'work_dirs', 'profile_threads'))
    p.add_argument('--out', help='write the comparison as JSON (atomically)')
    p.add_argument('--cfg-options', nargs='+', default=[], metavar='KEY=VALUE')
    a = p.parse_args(argv)
    if a.threads < 2 or a.batches < 1:
        raise SystemExit('[profile_threads] --threads must be >= 2 and --batches >= 1')

    def cmd(threads, tag):
        c = [sys.executable, PROFILE, a.config, '--data-root', a.data_root, '--batches',
             str(a.batches), '--repeats', '1', '--threads', str(threads), '--work-dir',
             osp.join(a.work_dir, tag)]
        return c + (['--cfg-options', *a.cfg_options] if a.cfg_options else [])
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    one = subprocess.run(cmd(a.threads, 'one'), capture_output=True, text=True, cwd=ROOT,
                         env=env)
    if one.returncode:
        raise SystemExit(f'[profile_threads] the {a.threads}-thread run failed:\n'
                         f'{one.stderr[-2000:]}')
    alone = _last_json(one.stdout, f'the {a.threads}-thread run')
    procs = [subprocess.Popen(cmd(1, f'single{i}'), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env)
             for i in range(a.threads)]
    side = []
    for i, pr in enumerate(procs):
        out, err = pr.communicate()
        if pr.returncode:
            raise SystemExit(f'[profile_threads] one-thread copy {i} failed:\n{err[-2000:]}')
        side.append(_last_json(out, f'one-thread copy {i}'))
    one_rate = 1 / alone['total_s']
    side_rate = sum(1 / r['total_s'] for r in side)
    res = dict(config=a.config, threads=a.threads,
               command='python tools/analysis_tools/profile_threads.py ' + ' '.join(
                   shlex.quote(x) for x in (sys.argv[1:] if argv is None else argv)),
               one_process_s_per_iter=alone['total_s'],
               side_by_side_s_per_iter=[r['total_s'] for r in side],
               one_process_iters_per_s=one_rate, side_by_side_iters_per_s=side_rate,
               throughput_ratio=side_rate / one_rate, one_process=alone, side_by_side=side)
    print(f'[profile_threads] one process on {a.threads} threads: {alone["total_s"]:.3f} s/iter '
          f'({one_rate:.3f} iter/s); {a.threads} one-thread processes side by side: '
          + ', '.join(f'{r["total_s"]:.3f}' for r in side)
          + f' s/iter ({side_rate:.3f} iter/s together): {side_rate / one_rate:.2f}x the '
          'throughput')
    if a.out:
        from mvsdet.io import atomic_write_bytes
        atomic_write_bytes(a.out, (json.dumps(res, indent=1) + '\n').encode())
        print(f'[profile_threads] wrote {a.out}')
    print(json.dumps({k: v for k, v in res.items() if k not in ('one_process', 'side_by_side')}))
    return 0


if __name__ == '__main__':
    sys.exit(main())
