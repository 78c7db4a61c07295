"""The warp's prefilter box size against the frames' density over the panorama's: PSNR against the scene per box.

320x240 frames (fx 260, fy 262 px/rad, principal point off centre) rendered out of the synthetic scene along its
true trajectory (12 s, 8 Hz, seed 2) are shrunk by n x n boxes (``panorama.prefilter``) and warped (feather) into
full equirects 1.5-3.5 times coarser than the frames; each panorama is scored against the scene resized to its size
(PIL's bilinear, antialiased). ``prefilter_factor`` picks the box the table favours: the ratio rounded up from .6.

    python benchmarks/prefilter.py
"""

from __future__ import annotations

import numpy as np
from PIL import Image

from orientrack import quat, synth
from orientrack.panorama import Camera, frame_orientations, psnr, render_frames_from_equirect, stitch
from orientrack.panorama.prefilter import prefilter_factor, shrink_frame, shrunk_camera

RATIOS = (1.5, 1.7, 1.9, 2.5, 2.9, 3.5)
BOXES = (1, 2, 3, 4)


def main() -> None:
    rec = synth.make_recording(synth.SynthConfig(duration_s=12.0, cam_rate_hz=8.0, seed=2))
    cam = Camera(320, 240, 260.0, 262.0, 171.3, 112.8)
    q = frame_orientations(rec.camera.t_s, rec.truth.t_s, quat.from_matrix(rec.truth.R_world_body), "slerp")
    images = render_frames_from_equirect(rec.scene, q, cam)
    print("ratio  panorama   " + "  ".join(f"n={n} dB" for n in BOXES) + "  picked")
    for ratio in RATIOS:
        w = 2 * int(round(np.pi * cam.fx / ratio))
        ref = np.asarray(Image.fromarray(rec.scene).resize((w, w // 2), Image.BILINEAR))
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
        print(f"{ratio:5.1f}  {w:>4}x{w // 2:<4}  " + "  ".join(cells) + f"  {picked:>6}", flush=True)


if __name__ == "__main__":
    main()
