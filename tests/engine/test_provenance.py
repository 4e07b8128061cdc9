"""mvsdet.engine.provenance: a file's sha256 read in blocks equals hashlib's over the whole
bytes (a file of several blocks and a partial last one)."""
import hashlib

import numpy as np

from mvsdet.engine.provenance import file_sha256


def test_file_sha256_over_several_blocks(tmp_path):
    data = np.random.default_rng(0).integers(0, 256, (3 << 20) + 12345, dtype=np.uint8).tobytes()
    p = tmp_path / 'blob.bin'
    p.write_bytes(data)
    assert file_sha256(str(p)) == hashlib.sha256(data).hexdigest()
    (tmp_path / 'empty').write_bytes(b'')
    assert file_sha256(str(tmp_path / 'empty')) == hashlib.sha256(b'').hexdigest()
