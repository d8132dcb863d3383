"""collab.v1 recordings: `Recorder` writes them (MCAP, zstd chunks, Foxglove images);
`read_recording` reads them back (leniently, for tests and inspection).

See docs/recording-format.md for the format.
"""

from .reader import Diagnostic, RecordedEpisode, RecordedStep, Recording, read_recording
from .recorder import PROFILE, CameraSpec, EpisodeSummary, Recorder, RecordingError, check_fps, check_uid

__all__ = [
    "PROFILE",
    "CameraSpec",
    "Diagnostic",
    "EpisodeSummary",
    "RecordedEpisode",
    "RecordedStep",
    "Recorder",
    "Recording",
    "RecordingError",
    "check_fps",
    "check_uid",
    "read_recording",
]
