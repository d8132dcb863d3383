"""Type stubs for collab._core, the pyo3 extension (python/src/lib.rs)."""

from os import PathLike
from typing import Any

class CollabError(Exception): ...
class IngestError(CollabError): ...
class DatasetError(CollabError): ...

def read_recording(path: str | PathLike[str]) -> dict[str, Any]:
    """Reads and validates a collab.v1 recording; raises IngestError when it is rejected."""

def dataset_info(root: str | PathLike[str]) -> dict[str, Any]:
    """meta/info.json of a LeRobot v3.0 dataset; raises DatasetError."""

def validate_dataset(root: str | PathLike[str]) -> list[str]:
    """Invariant violations as 'file: `field`: reason' strings; empty when valid."""

def encode_png(data: bytes, width: int, height: int) -> bytes:
    """PNG file of an 8-bit RGB image given as height*width*3 row-major bytes (fast mode)."""
