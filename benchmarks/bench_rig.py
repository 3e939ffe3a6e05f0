"""Benchmark: read and process a 10 s raw rig log at 111 kHz (1.11 M rows).

    PYTHONPATH=$PWD python benchmarks/bench_rig.py [--seconds 10] [--rate 111000]

Writes a synthetic raw log (rigid kinematics, 450 rpm, 2.5 N m) to a
temporary folder, then times parsing (`read_raw`), decoding (`decode_raw`)
and processing (`process_traces`) separately, against a baseline measured in
the same run: `np.loadtxt` on the same file (numpy's C parser).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

import bcvt_jax  # noqa: F401  (float64)
from bcvt_jax import (
    SEED_RATE,
    Params,
    decode_raw,
    process_traces,
    raw_from_traces,
    read_raw,
    rigid_traces,
    write_raw,
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=SEED_RATE)
    ap.add_argument("--no-baseline", action="store_true", help="skip the np.loadtxt baseline")
    args = ap.parse_args()
    p = Params().replace(brake_torque=2.5)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench_raw.txt"
        t0 = time.perf_counter()
        raw = raw_from_traces(rigid_traces(p, 450.0, duration=args.seconds, rate=args.rate))
        write_raw(path, raw)
        print(f"wrote {len(raw):,} rows, {path.stat().st_size / 1e6:.1f} MB "
              f"in {time.perf_counter() - t0:.1f} s")
        t_start = t0 = time.perf_counter()
        data, msgs = read_raw(path)
        t1 = time.perf_counter()
        tr = decode_raw(data, params=p, warnings_so_far=msgs)
        t2 = time.perf_counter()
        log = process_traces(tr)
        t3 = time.perf_counter()
        print(f"read_raw      {t1 - t0:6.2f} s")
        print(f"decode_raw    {t2 - t1:6.2f} s")
        print(f"process       {t3 - t2:6.2f} s")
        print(f"total         {t3 - t_start:6.2f} s  ({log.n_cycles} cycles, {log.rpm:.2f} rpm, "
              f"brake {log.brake_torque:.3f} N m)")
        if not args.no_baseline:
            t0 = time.perf_counter()
            base = np.loadtxt(path, skiprows=2)
            tb = time.perf_counter() - t0
            assert base.shape == data.shape
            print(f"baseline np.loadtxt {tb:6.2f} s; "
                  f"read_raw takes {(t1 - t_start) / tb:.2f}x its time")


if __name__ == "__main__":
    main()
