"""The warp's prefilter box size against the frames' density over the panorama's: PSNR against the scene per box.

320x240 frames (fx 260, fy 262 px/rad, principal point off centre) are rendered along the synthetic recording's
true trajectory (12 s, 8 Hz, seed 2) out of two scenes: the real 360-degree photo ``huginsample_durlach_saumarkt.jpg``
(at 4096 x 2048) and the synthetic scene. They are shrunk by n x n boxes (``panorama.prefilter``; n = 1: as they
are) and warped (feather) into full equirects 1.3-5 times coarser than the frames; each panorama is scored against
its scene downsampled to the panorama's size with a Lanczos filter, over the frames' footprint. The last column is
the box ``prefilter_factor`` picks.

    python benchmarks/prefilter.py [--data ../shared/data]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np
from PIL import Image

from orientrack import quat, synth
from orientrack.panorama import Camera, frame_orientations, psnr, render_frames_from_equirect, stitch
from orientrack.panorama.prefilter import prefilter_factor, shrink_frame, shrunk_camera

RATIOS = (1.3, 1.7, 2.0, 2.2, 2.4, 2.8, 3.0, 3.4, 3.6, 4.0, 4.6, 5.0)
BOXES = (1, 2, 3, 4)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path(os.environ.get("ORIENTRACK_DATA", "../shared/data")))
    args = ap.parse_args()
    rec = synth.make_recording(synth.SynthConfig(duration_s=12.0, cam_rate_hz=8.0, seed=2))
    cam = Camera(320, 240, 260.0, 262.0, 171.3, 112.8)
    q = frame_orientations(rec.camera.t_s, rec.truth.t_s, quat.from_matrix(rec.truth.R_world_body), "slerp")
    Image.MAX_IMAGE_PIXELS = None
    with Image.open(args.data / "images/equirect/huginsample_durlach_saumarkt.jpg") as im:
        photo = np.asarray(im.convert("RGB").resize((4096, 2048), Image.Resampling.LANCZOS))
    print("scene  ratio  panorama   " + "  ".join(f"n={n} dB" for n in BOXES) + "  picked")
    for name, scene in (("photo", photo), ("synth", rec.scene)):
        images = render_frames_from_equirect(scene, q, cam)
        for ratio in RATIOS:
            w = 2 * int(round(np.pi * cam.fx / ratio))
            ref = np.asarray(Image.fromarray(scene).resize((w, w // 2), Image.Resampling.LANCZOS))
            cells = []
            picked = 0
            for n in BOXES:
                res = stitch(
                    np.stack([shrink_frame(img, n) for img in images]),
                    q,
                    shrunk_camera(cam, n),
                    projection="equirect",
                    extent="full",
                    size=(w, w // 2),
                    method="warp",
                    blend="feather",
                    prefilter=False,
                )
                cells.append(f"{psnr(res.image, ref, res.image.any(axis=-1)):7.2f}")
                picked = prefilter_factor(cam, res.grid)
            print(
                f"{name:5}  {ratio:5.1f}  {w:>4}x{w // 2:<4}  " + "  ".join(cells) + f"  {picked:>6}",
                flush=True,
            )


if __name__ == "__main__":
    main()
