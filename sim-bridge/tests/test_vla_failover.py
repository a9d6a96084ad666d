"""crt-vla's restorer-loss decisions, with made-up arrival times (no bus, no clock): a missing
restored frame is noticed from its step number two frame periods after that step's corrupted frame
arrived, and fallback, hold and stop each do what they say; the period is measured from the frames."""

import pytest

from crt_bridge.bus import Received, keys
from crt_bridge.bus.wire import Frame
from crt_bridge.vla.failover import (
    BACK,
    FALLBACK,
    HOLD,
    LOST,
    STOP,
    STOPPED,
    UNMEASURED_PERIOD_S,
    WAITING_WINDOW,
    Event,
    Failover,
    Pick,
)

MS = 1_000_000  # ns
PERIOD_MS = 33


def frame(step: int, at_ms: float, episode: int = 0) -> Received[Frame]:
    return Received(Frame(episode=episode, step=step), int(at_ms * MS))


def picked(items) -> list[tuple[int, str]]:
    return [(item.received.message.step, "restored" if item.key == keys.CAM_RESTORED else "corrupted")
            for item in items if isinstance(item, Pick)]


def events(items) -> list[tuple[str, int]]:
    return [(item.what, item.step) for item in items if isinstance(item, Event)]


def healthy(failover: Failover, steps: range, restore_ms: float = 10.0) -> list:
    """Each step's corrupted frame at step * period, its restored frame restore_ms later."""
    out = []
    for step in steps:
        out += failover.corrupted(frame(step, step * PERIOD_MS))
        out += failover.expire(int((step * PERIOD_MS + restore_ms) * MS))
        out += failover.restored(frame(step, step * PERIOD_MS + restore_ms))
    return out


def test_fallback_acts_on_the_corrupted_frame_two_periods_late_then_returns():
    failover = Failover(FALLBACK, frame_period_s=PERIOD_MS / 1e3)
    assert picked(healthy(failover, range(3))) == [(0, "restored"), (1, "restored"), (2, "restored")]
    # Step 3's restored frame never comes: nothing at 65 ms, the corrupted frame at 66 ms.
    assert failover.corrupted(frame(3, 99)) == []
    assert failover.next_deadline_ns() == (99 + 66) * MS
    assert failover.expire((99 + 65) * MS) == []
    late = failover.expire((99 + 66) * MS)
    assert events(late) == [(LOST, 3)] and picked(late) == [(3, "corrupted")]
    assert "66 ms" in late[0].detail
    # While lost, every corrupted frame is acted on at once: no second wait.
    assert picked(failover.corrupted(frame(4, 132))) == [(4, "corrupted")]
    # The first restored frame back (of a step already answered) ends the loss ...
    back = failover.restored(frame(4, 150))
    assert events(back) == [(BACK, 4)] and picked(back) == []
    # ... and the next step waits for its restored frame again.
    assert failover.corrupted(frame(5, 165)) == []
    assert picked(failover.restored(frame(5, 175))) == [(5, "restored")]
    counts = failover.counts
    assert (counts.restorer_losses, counts.restorer_returns) == (1, 1)
    assert (counts.restored_frames, counts.fallback_frames, counts.unanswered_steps) == (4, 2, 0)


def test_after_a_loss_a_slow_restorer_costs_one_unrestored_step():
    """At 30 Hz a step's deadline falls when the step after next arrives: those steps keep their
    own deadlines, so a restorer that was only slow has them restored."""
    failover = Failover(FALLBACK, frame_period_s=PERIOD_MS / 1e3)
    healthy(failover, range(2))
    for step in (2, 3, 4):
        failover.corrupted(frame(step, step * PERIOD_MS))
    late = failover.expire((2 * PERIOD_MS + 66) * MS)
    assert events(late) == [(LOST, 2)] and picked(late) == [(2, "corrupted")]
    back = failover.restored(frame(3, 140))
    assert events(back) == [(BACK, 3)] and picked(back) == [(3, "restored")]
    assert picked(failover.restored(frame(4, 150))) == [(4, "restored")]
    assert (failover.counts.fallback_frames, failover.counts.unanswered_steps) == (1, 0)


def test_after_a_loss_a_dead_restorer_leaves_no_step_unanswered():
    failover = Failover(FALLBACK, frame_period_s=PERIOD_MS / 1e3)
    healthy(failover, range(2))
    for step in (2, 3, 4):
        failover.corrupted(frame(step, step * PERIOD_MS))
    assert picked(failover.expire((2 * PERIOD_MS + 66) * MS)) == [(2, "corrupted")]
    # Step 3's own deadline: answered, no second loss.
    assert failover.expire((3 * PERIOD_MS + 66) * MS) == [Pick(frame(3, 3 * PERIOD_MS), keys.CAM_CORRUPTED)]
    # A new frame while lost: the one still waiting first, then the new one, at once.
    assert picked(failover.corrupted(frame(5, 5 * PERIOD_MS))) == [(4, "corrupted"), (5, "corrupted")]
    assert (failover.counts.restorer_losses, failover.counts.fallback_frames) == (1, 4)
    assert failover.counts.unanswered_steps == 0


def test_hold_acts_on_nothing_for_the_missing_steps_and_takes_a_late_restored_frame():
    failover = Failover(HOLD, frame_period_s=PERIOD_MS / 1e3)
    healthy(failover, range(2))
    failover.corrupted(frame(2, 66))
    held = failover.expire(10_000 * MS)
    assert events(held) == [(LOST, 2)] and picked(held) == []
    assert failover.next_deadline_ns() is None, "a held step has no second deadline"
    failover.corrupted(frame(3, 10_010))
    assert failover.expire(20_000 * MS) == []
    # Step 3's restored frame comes (late): the restorer is back, step 3 acted on, step 2 given up.
    back = failover.restored(frame(3, 20_005))
    assert events(back) == [(BACK, 3)] and picked(back) == [(3, "restored")]
    assert failover.counts.fallback_frames == 0 and failover.counts.unanswered_steps == 1


def test_stop_stops_at_the_first_missing_frame():
    failover = Failover(STOP, frame_period_s=PERIOD_MS / 1e3)
    healthy(failover, range(2))
    failover.corrupted(frame(2, 66))
    stopped = failover.expire(200 * MS)
    assert events(stopped) == [(LOST, 2), (STOPPED, 2)] and picked(stopped) == []
    assert failover.stopped is not None and failover.state() == "stopped"
    assert failover.corrupted(frame(3, 99)) == [] and failover.restored(frame(3, 100)) == []
    assert failover.expire(10_000 * MS) == []


def test_the_period_is_measured_from_the_frames_while_the_restorer_delivers():
    failover = Failover(FALLBACK)
    assert failover.period_s == UNMEASURED_PERIOD_S
    # Two frames arriving bunched are not a period yet.
    failover.corrupted(frame(0, 0))
    failover.restored(frame(0, 1))
    failover.corrupted(frame(1, 2))
    failover.restored(frame(1, 3))
    assert failover.period_s == UNMEASURED_PERIOD_S
    failover = Failover(FALLBACK)
    healthy(failover, range(10))
    assert failover.period_s == pytest.approx(PERIOD_MS / 1e3)
    assert failover.deadline_s == pytest.approx(2 * PERIOD_MS / 1e3)
    # A frame the camera's latest-only path dropped counts as two periods over two steps.
    failover.corrupted(frame(11, 11 * PERIOD_MS))
    failover.restored(frame(11, 11 * PERIOD_MS + 5))
    assert failover.period_s == pytest.approx(PERIOD_MS / 1e3)
    # A lockstep bridge waiting out an action timeout while the restorer is lost is not the camera.
    failover.corrupted(frame(12, 12 * PERIOD_MS))
    failover.expire(10**12)
    failover.corrupted(frame(13, 12 * PERIOD_MS + 10_000))
    failover.restored(frame(13, 12 * PERIOD_MS + 10_005))
    assert failover.period_s == pytest.approx(PERIOD_MS / 1e3)


def test_the_period_is_the_cameras_even_when_frames_arrive_bunched():
    """A jittery link delivers frames in bursts: the period is read from when the camera sent them."""
    failover = Failover(FALLBACK)
    for step in range(12):
        arrival_ms = 200 * (step // 4) + step  # four at a time, 1 ms apart, every 200 ms
        received = frame(step, arrival_ms)
        received.message.hops.add(node="sim-bridge", recv_unix_ns=step * PERIOD_MS * MS,
                                  send_unix_ns=step * PERIOD_MS * MS)
        failover.corrupted(received)
        failover.restored(frame(step, arrival_ms + 0.5))
    assert failover.period_s == pytest.approx(PERIOD_MS / 1e3)


def test_stale_frames_and_other_episodes_are_never_acted_on_twice():
    failover = Failover(FALLBACK, frame_period_s=PERIOD_MS / 1e3)
    healthy(failover, range(3))
    # A duplicate, or an older step, is not a new step to act on.
    assert failover.corrupted(frame(1, 120)) == [] and failover.restored(frame(2, 121)) == []
    # A newer restored frame supersedes an older step still waiting.
    failover.corrupted(frame(3, 130))
    failover.corrupted(frame(4, 140))
    assert picked(failover.restored(frame(4, 150))) == [(4, "restored")]
    assert failover.counts.unanswered_steps == 1 and failover.next_deadline_ns() is None
    # Another episode is new whatever its id (the warm-up's is the largest).
    failover.corrupted(frame(0, 200, episode=7))
    assert picked(failover.restored(frame(0, 210, episode=7))) == [(0, "restored")]


def test_a_late_frame_of_the_episode_before_is_stale_after_the_next_episode_began():
    """A jittery link delivers episode 0's last restored frame after episode 1's first corrupted
    one: the camera sent it earlier, so acting on it would be an older step after a newer one."""

    def sent(step: int, at_ms: float, episode: int, camera_ms: float) -> Received[Frame]:
        received = frame(step, at_ms, episode)
        received.message.hops.add(node="sim-bridge", recv_unix_ns=int(camera_ms * MS), send_unix_ns=int(camera_ms * MS))
        return received

    failover = Failover(FALLBACK, frame_period_s=PERIOD_MS / 1e3)
    failover.lost = True  # acting on every corrupted frame as it comes
    assert picked(failover.corrupted(sent(149, 500, 0, camera_ms=400))) == [(149, "corrupted")]
    assert picked(failover.corrupted(sent(0, 533, 1, camera_ms=433))) == [(0, "corrupted")]
    # Not acted on (it still says the restorer is back), nor is a late corrupted frame of episode 0.
    assert picked(failover.restored(sent(149, 560, 0, camera_ms=400))) == []
    assert failover.corrupted(sent(148, 561, 0, camera_ms=367)) == [] and failover.next_deadline_ns() is None
    # The same episode id sent again later (another condition of an evaluation) is new.
    assert failover.corrupted(sent(0, 900, 0, camera_ms=800)) == []
    assert picked(failover.restored(sent(0, 910, 0, camera_ms=800))) == [(0, "restored")]


def test_what_waits_is_bounded():
    failover = Failover(HOLD, frame_period_s=PERIOD_MS / 1e3)
    for step in range(WAITING_WINDOW + 5):
        failover.corrupted(frame(step, step * PERIOD_MS))
    # The oldest five were given up; the oldest still waiting is step 5.
    assert failover.counts.unanswered_steps == 5
    assert failover.next_deadline_ns() == (5 * PERIOD_MS + 2 * PERIOD_MS) * MS


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="unknown restorer-loss policy"):
        Failover("retry")
    with pytest.raises(ValueError, match="frame period"):
        Failover(FALLBACK, frame_period_s=0.0)
    with pytest.raises(ValueError, match="deadline must be in"):
        Failover(FALLBACK, deadline_periods=2.5)


def test_a_shorter_deadline_notices_sooner():
    failover = Failover(FALLBACK, frame_period_s=PERIOD_MS / 1e3, deadline_periods=1.5)
    failover.corrupted(frame(0, 0))
    assert failover.expire(49 * MS) == []
    assert events(failover.expire(50 * MS)) == [(LOST, 0)]
