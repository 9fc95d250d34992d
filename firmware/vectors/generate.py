"""Write the firmware's test vectors (a C file) from the Python reference.

Usage: ``python firmware/vectors/generate.py OUT.c [--quick]``; then
``make -C firmware cross-vectors VECTORS=OUT.c`` (or copy it to
``firmware/build/vectors.c``); from an installed package the directory is
``magman.firmware.FIRMWARE_DIR`` (``magman/_firmware``) and make needs a writable
``BUILD=DIR``.  The vectors are generated, not committed: they
follow the Python reference (``magman.firmware_vectors.write_vectors_c``, ~6 s for the
full set, 2.6 MB of C).
"""

from __future__ import annotations

import argparse
import json

from magman import firmware_vectors as fv


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", help="the C file to write, e.g. firmware/build/vectors.c")
    ap.add_argument("--quick", action="store_true", help="the default test suite's short set")
    args = ap.parse_args()
    counts = fv.write_vectors_c(args.out, fv.QUICK_CASES if args.quick else fv.STEP_CASES)
    print(json.dumps({"out": args.out, "vectors": counts, "total": sum(counts.values())}))


if __name__ == "__main__":
    main()
