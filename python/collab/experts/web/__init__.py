"""Web teleoperation: a person plays the expert in a browser (docs/teleop.md).

| module | holds |
| --- | --- |
| `config.py` | `TeleopConfig` (the ``collab teleop`` flags) |
| `keys.py` | the keys and the action each makes |
| `schedule.py` | `TakeOverSchedule`: fixed-interval:N plus take-over |
| `plan.py` | `EpisodePlan`: which episode each session gets next |
| `session.py` | `OperatorSession` (one browser's environment, episodes, recordings), `WebExpert` |
| `server.py` | `TeleopServer`: the page and its JSON API (standard library HTTP server) |
| `page.html` | the page: plain HTML and JavaScript, no build step |
| `command.py` | ``collab teleop`` |

Importing the package loads the config only; the server and sessions need ``collab[sim]``.
"""

from .config import TeleopConfig

__all__ = ["OperatorSession", "TakeOverSchedule", "TeleopConfig", "TeleopServer", "WebExpert"]


def __getattr__(name: str):
    if name == "TeleopServer":
        from .server import TeleopServer

        return TeleopServer
    if name in ("OperatorSession", "WebExpert"):
        from . import session

        return getattr(session, name)
    if name == "TakeOverSchedule":
        from .schedule import TakeOverSchedule

        return TakeOverSchedule
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
