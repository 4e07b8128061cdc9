#!/usr/bin/env bash
# Distributed training: torchrun starts NGPUS processes of tools/train.py, each a rank of
# mmengine's Runner with the model in DDP (MMDistributedDataParallel). Without CUDA the ranks are
# CPU processes over gloo (used by the tests).
#
#   tools/dist_train.sh CONFIG NGPUS [tools/train.py arguments ...]
#
# The batch size of a config is per process: the total batch is NGPUS x batch_size (scale the
# learning rate with --auto-scale-lr). Multi-node: NNODES, NODE_RANK, MASTER_ADDR; PORT picks the
# rendezvous port (default 29500); PYTHON the interpreter (default: the project's .venv if any).
set -euo pipefail
if [ $# -lt 2 ]; then
    echo "usage: $0 CONFIG NGPUS [tools/train.py arguments ...]" >&2
    exit 2
fi
CONFIG=$1
NGPUS=$2
shift 2
ROOT=$(cd "$(dirname "$0")/.." && pwd)
if [ -z "${PYTHON:-}" ]; then
    if [ -x "$ROOT/.venv/bin/python" ]; then PYTHON="$ROOT/.venv/bin/python"; else PYTHON=python; fi
fi
exec "$PYTHON" -m torch.distributed.run \
    --nnodes="${NNODES:-1}" --node_rank="${NODE_RANK:-0}" --master_addr="${MASTER_ADDR:-127.0.0.1}" \
    --master_port="${PORT:-29500}" --nproc_per_node="$NGPUS" \
    "$ROOT/tools/train.py" "$CONFIG" --launcher pytorch "$@"
