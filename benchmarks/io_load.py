"""How long the loaders take: the restricted (pure-Python) unpickler against plain ``pickle.load``.

Run: ``python benchmarks/io_load.py`` (reads ``$ORIENTRACK_DATA``, default ``../shared/data``). Prints one line
per file family and a synthetic camera stack of the course's size (320 x 240 x 3 x K uint8).
"""

from __future__ import annotations

import os
import pickle
import tempfile
import time
from pathlib import Path

import numpy as np

from orientrack.io import load_broad, load_camera, load_imu, load_vicon, safe_pickle_load

DATA = Path(
    os.environ.get("ORIENTRACK_DATA", Path(__file__).resolve().parent.parent / ".." / "shared" / "data")
)


def best_of(fn, repeat: int = 3) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def plain_pickle(path: Path) -> object:
    with open(path, "rb") as fh:
        return pickle.load(fh, encoding="latin1")


def main() -> None:
    ece = DATA / "ece276a"
    rows = []
    imu_p = sorted((ece / "trainset" / "imu").glob("*.p")) + sorted((ece / "testset" / "imu").glob("*.p"))
    vicon_p = sorted((ece / "trainset" / "vicon").glob("*.p"))
    for label, files, loader in [
        ("IMU .p (11 files)", imu_p, load_imu),
        ("VICON .p (9 files)", vicon_p, load_vicon),
        ("IMU .mat (13 files)", sorted((ece / "ese650_mat" / "imu").glob("*.mat")), load_imu),
        ("VICON .mat (9 files)", sorted((ece / "ese650_mat" / "vicon").glob("*.mat")), load_vicon),
        ("BROAD .mat (8 files)", sorted((DATA / "broad" / "data_mat").glob("*.mat")), load_broad),
    ]:
        if not files:
            continue
        t_loader = best_of(lambda files=files, loader=loader: [loader(f) for f in files])
        t_plain = None
        if files[0].suffix == ".p":
            t_safe = best_of(lambda files=files: [safe_pickle_load(f) for f in files])
            t_plain = best_of(lambda files=files: [plain_pickle(f) for f in files])
            rows.append((label, t_loader, t_safe, t_plain))
        else:
            rows.append((label, t_loader, None, None))

    with tempfile.TemporaryDirectory() as tmp:
        k = 1000  # ~230 MB, a quarter of the largest course camera file
        rng = np.random.default_rng(0)
        cam = rng.integers(0, 256, (240, 320, 3, k), dtype=np.uint8)
        for protocol in (2, 4):
            path = Path(tmp) / f"cam_p{protocol}.p"
            path.write_bytes(
                pickle.dumps({"cam": cam, "ts": np.arange(k, dtype=float)[None]}, protocol=protocol)
            )
            size_mb = path.stat().st_size / 1e6
            t_loader = best_of(lambda path=path: load_camera(path), 2)
            t_safe = best_of(lambda path=path: safe_pickle_load(path), 2)
            t_plain = best_of(lambda path=path: plain_pickle(path), 2)
            rows.append((f"camera .p protocol {protocol} ({size_mb:.0f} MB)", t_loader, t_safe, t_plain))

    print(f"{'input':<34} {'loader s':>9} {'safe_pickle s':>14} {'pickle.load s':>14}")
    for label, t_loader, t_safe, t_plain in rows:
        safe = f"{t_safe:14.3f}" if t_safe is not None else f"{'-':>14}"
        plain = f"{t_plain:14.3f}" if t_plain is not None else f"{'-':>14}"
        print(f"{label:<34} {t_loader:9.3f} {safe} {plain}")


if __name__ == "__main__":
    main()
