"""collab.v1 recordings: `Recorder` writes them (MCAP, zstd chunks, Foxglove images);
`read_recording` reads them back (leniently, for tests and inspection).

See docs/recording-format.md for the format.
"""

from .reader import RecordedEpisode, RecordedStep, Recording, read_recording
from .recorder import PROFILE, CameraSpec, EpisodeSummary, Recorder, RecordingError

__all__ = [
    "PROFILE",
    "CameraSpec",
    "EpisodeSummary",
    "RecordedEpisode",
    "RecordedStep",
    "Recorder",
    "Recording",
    "RecordingError",
    "read_recording",
]
