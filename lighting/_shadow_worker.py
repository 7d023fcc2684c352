"""The shadow-ray helper process (``python -m lighting._shadow_worker``).

Reads length-prefixed pickled requests ``(scene_id, triangles or None, origins, normals,
light_dirs, start, batch)`` from standard input and writes ``(ok, result)`` replies to standard
output, until standard input closes. Started by :mod:`lighting.shadows`; not for direct use.
"""

from __future__ import annotations

import pickle
import struct
import sys


def main() -> None:
    from hullsplat.lighting.shadows import _worker_visibility

    inp, out = sys.stdin.buffer, sys.stdout.buffer
    while True:
        head = inp.read(8)
        if len(head) < 8:
            return
        (size,) = struct.unpack("<Q", head)
        args = pickle.loads(inp.read(size))
        try:
            reply = (True, _worker_visibility(*args))
        except Exception as e:  # noqa: BLE001 - reported back to the caller
            reply = (False, f"{type(e).__name__}: {e}")
        body = pickle.dumps(reply, protocol=pickle.HIGHEST_PROTOCOL)
        out.write(struct.pack("<Q", len(body)))
        out.write(body)
        out.flush()


if __name__ == "__main__":
    main()
