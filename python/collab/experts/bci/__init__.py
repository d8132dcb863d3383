"""The SSVEP brain-computer-interface expert's signal processing (docs/bci.md).

- `ssvep`: the target set (8 stimulus frequencies on 8..15 Hz -> +-x, +-y, +-z, gripper
  open / close) and the sine/cosine references;
- `decode`: CCA and filter-bank CCA decoders;
- `simulate`: simulated SSVEP EEG at a per-channel SNR and a simulated user who attends the
  target a scripted expert's move maps to;
- `metrics`: accuracy and Wolpaw's information transfer rate;
- `evaluate`: ``collab bci evaluate``;
- `lsl`: a Lab Streaming Layer inlet for headsets (pylsl, imported when one opens);
- `expert`: ``bci-sim``, the simulated user and decoder as an asynchronous expert;
- `compare`: ``collab bci compare``, pure BCI control against BCI + policy in wall time.

Importing this package loads numpy only; scipy is imported when an FBCCA decoder is built.
"""

from .config import BCICompareConfig, BCIEvaluateConfig, DecoderConfig, SimConfig
from .decode import CCADecoder, Decision, FBCCADecoder, canonical_correlations, make_decoder
from .expert import SimulatedBCIExpert
from .metrics import accuracy, itr_bits_per_min, wolpaw_bits
from .simulate import BCIDecision, SimulatedBCI, SimulatedUser, signal_power, simulate_ssvep
from .ssvep import MOVES, TargetSet, frequencies, references

__all__ = [
    "MOVES",
    "BCICompareConfig",
    "BCIDecision",
    "BCIEvaluateConfig",
    "CCADecoder",
    "Decision",
    "DecoderConfig",
    "FBCCADecoder",
    "SimConfig",
    "SimulatedBCI",
    "SimulatedBCIExpert",
    "SimulatedUser",
    "TargetSet",
    "accuracy",
    "canonical_correlations",
    "frequencies",
    "itr_bits_per_min",
    "make_decoder",
    "references",
    "signal_power",
    "simulate_ssvep",
    "wolpaw_bits",
]
