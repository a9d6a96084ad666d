"""How often crt-vla lost the restored stream, and got it back, in each episode.

crt-vla counts for its whole life how often the restorer was lost and came back, and how many
steps it acted on an unrestored frame instead (``restorer_losses``, ``restorer_returns``,
``fallback_frames`` in the settings of its ``NodeHealth``; :mod:`crt_bridge.vla.failover`). An
episode's share is the difference of the readings after the episode before it and after itself:
in lockstep the bridge has the action of an episode's last step when the episode ends, so crt-vla
has counted that episode by then, and between episodes no frame goes round. A crt-vla that
reports no such counts (one without the failover) counts as zero.
"""

from __future__ import annotations

from collections.abc import Iterable

from crt_bridge.bus import Unanswered
from crt_bridge.bus.health import read_health
from crt_bridge.eval.graph import POLICY_NODE, EvalError

# The episode record's name for each count, and crt-vla's.
FIELDS = {"restorer_losses": "restorer_losses", "restorer_returns": "restorer_returns",
          "unrestored_steps": "fallback_frames"}


def counts_of(settings: dict[str, str]) -> dict[str, int]:
    """The episode-record fields from a NodeHealth's settings; a malformed count is refused."""
    out = {}
    for field, setting in FIELDS.items():
        text = settings.get(setting, "0")
        if not text.isdigit():
            raise EvalError(f"{POLICY_NODE} reports {setting}={text!r}, not a count")
        out[field] = int(text)
    return out


def totals(records: Iterable[dict]) -> dict[str, int]:
    """Each count summed over episode records (a record made before the counts existed adds 0)."""
    records = list(records)
    return {field: sum(record.get(field, 0) for record in records) for field in FIELDS}


class RestorerTally:
    """Reads crt-vla's counts once per episode and hands out the difference."""

    def __init__(self, session, patience: float = 5.0):
        self.session = session
        self.patience = patience
        self._last: dict[str, int] | None = None

    def _read(self) -> dict[str, int]:
        try:
            return counts_of(dict(read_health(self.session, POLICY_NODE, patience=self.patience).settings))
        except Unanswered as err:
            raise EvalError(f"{POLICY_NODE} stopped answering its health: {err}") from err

    def start(self) -> None:
        """Before a condition's first episode (after its warm-up, whose frames are no episode's)."""
        self._last = self._read()

    def episode(self) -> dict[str, int]:
        """The counts of the episode that just ended."""
        now = self._read()
        last = self._last if self._last is not None else now
        self._last = now
        return {field: now[field] - last[field] for field in FIELDS}
