"""How often crt-vla lost the restored stream, and got it back, in each episode; and, when the
graph restores, what crt-node did with that episode's frames.

crt-vla counts for its whole life how often the restorer was lost and came back, and how many
steps it acted on an unrestored frame instead (``restorer_losses``, ``restorer_returns``,
``fallback_frames`` in the settings of its ``NodeHealth``; :mod:`crt_bridge.vla.failover`).
crt-node counts the frames it published, the images its detect gate passed through unrestored,
and the images whose restoration failed (``messages.out``, ``images_passed_through``,
``images_failed``). An episode's share is the difference of the readings after the episode before
it and after itself: in lockstep the bridge has the action of an episode's last step when the
episode ends, so both nodes have counted that episode by then, and between episodes no frame goes
round. (In an unrestored condition crt-node is off the lockstep path, so its count of an episode can
be a frame off at the episode's edges; the condition's sum still holds every frame it handled.) A
crt-vla that reports no such counts (one without the failover) counts as zero; a record made
without crt-node's counts has none, and its sums say so by leaving them out.
"""

from __future__ import annotations

from collections.abc import Iterable

from crt_bridge.bus import Unanswered
from crt_bridge.bus.health import read_health
from crt_bridge.eval.graph import CRT_NODE, POLICY_NODE, EvalError

# The episode record's name for each count, and crt-vla's.
FIELDS = {"restorer_losses": "restorer_losses", "restorer_returns": "restorer_returns",
          "unrestored_steps": "fallback_frames"}
# The same for crt-node's (``frames_out`` is its NodeHealth's ``messages.out``).
CRT_FIELDS = {"crt_frames_out": "frames_out", "gate_passed_through": "images_passed_through",
              "restore_failed": "images_failed"}


def counts_of(settings: dict[str, str], fields: dict[str, str] = FIELDS, node: str = POLICY_NODE) -> dict[str, int]:
    """The episode-record fields from a NodeHealth's settings; a malformed count is refused."""
    out = {}
    for field, setting in fields.items():
        text = settings.get(setting, "0")
        if not text.isdigit():
            raise EvalError(f"{node} reports {setting}={text!r}, not a count")
        out[field] = int(text)
    return out


def totals(records: Iterable[dict]) -> dict[str, int]:
    """Each count summed over episode records (a record made before crt-vla's counts existed adds
    0); crt-node's only where every record has them, so a sum never counts missing readings as 0."""
    records = list(records)
    out = {field: sum(record.get(field, 0) for record in records) for field in FIELDS}
    return out | (crt_node_sums(records) or {})


def crt_node_sums(records: list[dict]) -> dict[str, int] | None:
    """crt-node's counts summed over ``records``; None unless every record has them."""
    if not records or not all(field in record for record in records for field in CRT_FIELDS):
        return None
    return {field: sum(record[field] for record in records) for field in CRT_FIELDS}


def crt_node_by_condition(conditions: list[str], records: list[dict]) -> dict[str, dict[str, int]]:
    """crt-node's counts summed per condition, for the conditions whose every record has them."""
    sums = {name: crt_node_sums([record for record in records if record["condition"] == name])
            for name in conditions}
    return {name: counts for name, counts in sums.items() if counts is not None}


class RestorerTally:
    """Reads crt-vla's counts (and with ``crt_node``, crt-node's) once per episode and hands out
    the difference."""

    def __init__(self, session, patience: float = 5.0, crt_node: bool = False):
        self.session = session
        self.patience = patience
        self.crt_node = crt_node
        self._last: dict[str, int] | None = None

    def _health(self, node: str):
        try:
            return read_health(self.session, node, patience=self.patience)
        except Unanswered as err:
            raise EvalError(f"{node} stopped answering its health: {err}") from err

    def _read(self) -> dict[str, int]:
        counts = counts_of(dict(self._health(POLICY_NODE).settings))
        if self.crt_node:
            health = self._health(CRT_NODE)
            settings = dict(health.settings, frames_out=str(health.messages.out))
            counts |= counts_of(settings, CRT_FIELDS, CRT_NODE)
        return counts

    def start(self) -> None:
        """Before a condition's first episode (after its warm-up, whose frames are no episode's)."""
        self._last = self._read()

    def episode(self) -> dict[str, int]:
        """The counts of the episode that just ended."""
        now = self._read()
        last = self._last if self._last is not None else now
        self._last = now
        return {field: now[field] - last[field] for field in now}
