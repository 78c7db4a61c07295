"""The end-to-end runs behind the command line: files in, calibrated samples, trajectories, scores, pictures out.

The stages, in the order a run takes them: :mod:`~orientrack.pipeline.inputs` (a recording loaded, calibrated,
its gyro dropouts found), :mod:`~orientrack.pipeline.tracking` (the solvers, the peers, :func:`track`),
:mod:`~orientrack.pipeline.scoring` (the truth on the IMU samples, the scores), :mod:`~orientrack.pipeline.checking`
(the truth against the gyro), :mod:`~orientrack.pipeline.uncertainty` (the GN solution's tilt and heading σ),
:mod:`~orientrack.pipeline.camera` (the camera's model, lens and mount; its frames as pinhole images),
:mod:`~orientrack.pipeline.stitching` (the panorama) and :mod:`~orientrack.pipeline.writing` (the output files);
:mod:`~orientrack.pipeline.table2` runs the original report's table, :mod:`~orientrack.pipeline.synthetic_files`
saves a synthetic recording in the ECE276A formats, :mod:`~orientrack.pipeline.calibrating` fits a calibration
(``orientrack calibrate``). The package strings the stages together and holds no math of
its own. Every output file is written through a temporary file and renamed, so an interrupted run never leaves a
half-written one.
"""

from orientrack.pipeline.calibrating import calibrate, calibration_input, save_calibration
from orientrack.pipeline.camera import describe_clock, load_frames
from orientrack.pipeline.checking import truth_check_report
from orientrack.pipeline.config import SOLVERS, Progress, TrackConfig, TrackOutputs
from orientrack.pipeline.inputs import Recording, load_recording, load_truth, read_calibration
from orientrack.pipeline.stitching import build_panorama, refine_note
from orientrack.pipeline.synthetic_files import write_synthetic_files
from orientrack.pipeline.table2 import report
from orientrack.pipeline.tracking import track
from orientrack.pipeline.writing import TRACK_FILES, check_out_dir, prepare_out_dir, write_track_outputs

__all__ = [
    "SOLVERS",
    "TRACK_FILES",
    "Progress",
    "Recording",
    "TrackConfig",
    "TrackOutputs",
    "build_panorama",
    "calibrate",
    "calibration_input",
    "check_out_dir",
    "describe_clock",
    "load_frames",
    "load_recording",
    "read_calibration",
    "refine_note",
    "load_truth",
    "prepare_out_dir",
    "report",
    "save_calibration",
    "track",
    "truth_check_report",
    "write_synthetic_files",
    "write_track_outputs",
]
