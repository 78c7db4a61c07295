"""The warp's prefilter: a Gaussian of σ = k (r - 1.3) frame pixels (r: the frames' density over the panorama's)
for k = 0.35 / 0.5 / 0.7, against no filter and against shrinking the frames by whole n x n boxes (the best of
n = 2, 3, 4), by PSNR against the scene.

320x240 frames (fx 260, fy 262 px/rad, principal point off centre) are rendered along the synthetic recording's
true trajectory (12 s, 8 Hz, seed 2) out of two scenes, each first Lanczos-downsampled to the frames' own density
(1634 x 817: a camera's frames are band-limited at their pixel pitch; frames sampled from a much finer scene carry
aliasing of their own, which a blur then removes too): the real 360-degree photo
``huginsample_durlach_saumarkt.jpg`` and the synthetic scene. They are warped (feather) into full equirects 1.7-5
times coarser than the frames; each panorama is scored against the full-resolution scene Lanczos-downsampled to the
panorama's size, over the frames' footprint. ``stitch`` uses k = 0.5 (``panorama.prefilter.SIGMA_FACTOR``), none
below σ 0.25 px.

    python benchmarks/prefilter.py [--data ../shared/data]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from orientrack import quat, synth
from orientrack.panorama import Camera, frame_orientations, psnr, render_frames_from_equirect, stitch
from orientrack.panorama.prefilter import MIN_SIGMA_PX, SIGMA_FACTOR, SIGMA_START, blur_frame

RATIOS = (1.7, 1.9, 2.2, 2.7, 3.5, 5.0)
FACTORS = (0.35, 0.5, 0.7)
BOXES = (2, 3, 4)


def _boxed(images: np.ndarray, cam: Camera, n: int) -> tuple[np.ndarray, Camera]:
    """Frames averaged over n x n boxes and their camera (pixel i's centre at i)."""
    h, w = cam.height // n, cam.width // n
    small = images[:, : h * n, : w * n].reshape(len(images), h, n, w, n, 3).mean(axis=(2, 4))
    box = Camera(w, h, cam.fx / n, cam.fy / n, (cam.cx + 0.5) / n - 0.5, (cam.cy + 0.5) / n - 0.5)
    return np.rint(small).astype(np.uint8), box


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path(os.environ.get("ORIENTRACK_DATA", "../shared/data")))
    args = ap.parse_args()
    rec = synth.make_recording(synth.SynthConfig(duration_s=12.0, cam_rate_hz=8.0, seed=2))
    cam = Camera(320, 240, 260.0, 262.0, 171.3, 112.8)
    q = frame_orientations(rec.camera.t_s, rec.truth.t_s, quat.from_matrix(rec.truth.R_world_body), "slerp")
    Image.MAX_IMAGE_PIXELS = None
    with Image.open(args.data / "images/equirect/huginsample_durlach_saumarkt.jpg") as im:
        photo = im.convert("RGB")
    w_frames = 2 * int(round(np.pi * cam.fx))  # the frames' density, 260 px/rad
    gauss = "  ".join(f"k={k:.2f}" + ("*" if k == SIGMA_FACTOR else " ") for k in FACTORS)
    print(f"scene  ratio  panorama    none  {gauss}  best box (n)")
    for name, source in (("photo", photo), ("synth", Image.fromarray(rec.scene))):
        scene = np.asarray(source.resize((w_frames, w_frames // 2), Image.Resampling.LANCZOS))
        images = render_frames_from_equirect(scene, q, cam)
        for ratio in RATIOS:
            w = 2 * int(round(np.pi * cam.fx / ratio))
            ref = np.asarray(source.resize((w, w // 2), Image.Resampling.LANCZOS))

            def score(frames: np.ndarray, camera: Camera) -> float:
                res = stitch(
                    frames,
                    q,
                    camera,
                    projection="equirect",
                    extent="full",
                    size=(w, w // 2),  # noqa: B023 - used within the loop
                    method="warp",
                    blend="feather",
                    prefilter=False,
                )
                return psnr(res.image, ref, res.image.any(axis=-1))  # noqa: B023

            cells = [f"{score(images, cam):6.2f}"]
            for k in FACTORS:
                sigma = k * (ratio - SIGMA_START)
                if sigma < MIN_SIGMA_PX:
                    cells.append(f"{'(none)':>7}")
                    continue
                cells.append(f"{score(np.stack([blur_frame(f, sigma, cv2) for f in images]), cam):7.2f}")
            boxes = {n: score(*_boxed(images, cam, n)) for n in BOXES}
            best = max(boxes, key=boxes.__getitem__)
            print(
                f"{name:5}  {ratio:5.1f}  {w:>4}x{w // 2:<4}  "
                + "  ".join(cells)
                + f"  {boxes[best]:7.2f} ({best})"
            )


if __name__ == "__main__":
    main()
