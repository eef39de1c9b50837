"""The plant's command rules: which wrench is applied over each control step, and why (ROS-free).

One :class:`CommandArbiter` holds every rule that decides the wrench over [t_k, t_k+1): the
stamp window, the command lag, duplicates and conflicts, stale, future and late stamps, the
lockstep timeout policy and its interplay with the watchdog, and the actuators' limits.
``plant_sim`` (over DDS) and :func:`rvd.sim.closed_loop.run_closed_loop_estimated` (in process)
both call it; its verdicts and its watchdog are the functions of :mod:`rvd.sim.stepping`, which
the compiled kernel calls too, so every loop applies the same wrenches by construction.

Stamps are integer nanoseconds; the command of step k is stamped t_k = k T. With a command lag
of D steps (the estimator's transport delay), a command stamped t_i with k − D ≤ i ≤ k may
serve step k: the newest not yet taken. Per step the arbiter records a :class:`StepState`.

Refusals (counted per reason in :attr:`CommandArbiter.refusals`, never applied):
``non_finite``; ``off_grid`` (a stamp that is no step's); ``future`` (a step not reached yet);
``stale`` (older than the window, or than a command already taken); ``conflict`` (a second,
*different* command for a stamp already taken: evidence of a second source). The same command
again for a stamp already taken (e.g. the answer to the repeated start-up step) is no refusal:
it is counted as ``repeated_commands`` and not applied twice.

Every offered command is counted in exactly one of ``accepted_commands``, ``repeated_commands``
and the refusals (``refused_commands_total``).
"""
from __future__ import annotations

from enum import Enum, IntEnum

import numpy as np

from rvd.base.keys import keys
from rvd.sim.safety import saturate
from rvd.sim.stepping import ACCEPT, REASONS, REPEAT, CommandWatchdog, check_lag, command_verdict, in_window


_WIRE_REASONS = ("malformed", "oversized", "unsupported_encoding", "wrong_frame")
#: The keys of :meth:`CommandArbiter.values` (on /rvd/plant/status and in the results).
ARBITER_KEYS = keys(
    ("accepted_commands", "wrenches taken: applied (lockstep) or held from their arrival on (realtime)"),
    ("repeated_commands", "the wrench already taken for its stamp, again (the answer to a repeated step): not "
                          "applied twice"),
    ("timeouts", "lockstep: steps whose wrench did not come within lockstep_timeout_s"),
    ("late_commands", "realtime: steps that ended without their own wrench (the newest one held)"),
    ("late_taken_commands", "realtime: wrenches that arrived after their step ended (held from then on)"),
    ("clipped_commands", "wrenches clipped to the actuator limits of scenario.actuator"),
    ("refused_commands_<reason>", "wrenches refused, per reason", _WIRE_REASONS + tuple(REASONS.values())),
    ("refused_commands_total", "wrenches refused, all reasons"),
    ("watchdog_active", "true while the zero wrench is applied for lack of commands"),
    ("watchdog_periods", "N: the zero wrench from the N-th consecutive step without a fresh valid command"),
    ("steps_without_command", "the current count of such steps"),
    ("watchdog_trips", "times the watchdog engaged"),
    ("watchdog_steps", "steps it applied the zero wrench over"),
    ("watchdog_releases", "times commands came back while it was engaged"),
    ("command_lag_steps", "command_lag_s in whole periods"),
)


class StepState(IntEnum):
    """What was applied over a control step (the ``command_state`` of the results)."""
    NONE = 0        # the step has not ended
    ANSWERED = 1    # its own command (lockstep: a stamp in the window; realtime: arrived in time)
    HELD = 2        # none in time: lockstep timeout -> timeout_policy; realtime -> the latest one held
    LAG_FILL = 3    # zero wrench: no answer can exist yet (the first D steps of a command lag)
    WATCHDOG = 4    # zero wrench: no fresh command for watchdog_periods steps


class Verdict(Enum):
    """What became of an offered command."""
    APPLY = "apply"        # lockstep: apply it now over step k (the step is answered)
    TAKEN = "taken"        # realtime: taken, held from now on
    REPEAT = "repeat"      # the command already taken for its stamp, again: counted, not applied twice
    REFUSED = "refused"    # see CommandArbiter.refusals / last_reason


class CommandArbiter:
    """Decides the wrench over each of the K steps of a run.

    ``mode`` ``lockstep`` or ``realtime``; ``lag_steps`` D; ``timeout_policy`` ``hold_last`` or
    ``zero``; ``watchdog_periods`` N; ``limits`` (6,) per-axis actuator limits (N, N m).
    """

    def __init__(self, steps: int, period_ns: int, *, mode: str = "lockstep", lag_steps: int = 0,
                 timeout_policy: str = "hold_last", watchdog_periods: int = 5, limits=None):
        if mode not in ("lockstep", "realtime"):
            raise ValueError(f"mode must be lockstep or realtime, not {mode!r}")
        if timeout_policy not in ("hold_last", "zero"):
            raise ValueError(f"timeout_policy must be hold_last or zero, not {timeout_policy!r}")
        check_lag(lag_steps, steps)
        self.K, self.T_ns, self.mode, self.lag, self.policy = (
            steps, int(period_ns), mode, int(lag_steps), timeout_policy)
        self.watchdog = CommandWatchdog(watchdog_periods)
        self.limits = np.full(6, np.inf) if limits is None else np.asarray(limits, float)
        self.state = np.zeros(steps, dtype=np.int8)
        self.received = np.zeros(steps, dtype=np.int8)    # 1: a fresh valid command arrived during the step
        self.applied = np.full((steps, 6), np.nan)         # the (clipped) wrench over each step
        self._taken = np.zeros(steps + 1, dtype=bool)      # stamp indices whose command was taken
        self._taken_u = np.zeros((steps + 1, 6))           # ... and that command, as received
        self._latest = -1                                  # stamp index of the newest command taken
        self._u_last = np.zeros(6)                         # applied over the previous step
        self._u_latest = np.zeros(6)                       # realtime: the newest command taken (held)
        self.counters = dict(accepted_commands=0, repeated_commands=0, timeouts=0, late_commands=0,
                             late_taken_commands=0, clipped_commands=0)
        from rvd.base.refusals import Refusals
        self.refusals = Refusals()
        self.last_reason = ""

    # --- commands ------------------------------------------------------------------------
    def offer(self, k: int, stamp_ns: int, u) -> Verdict:
        """A command stamped ``stamp_ns`` arrives while step ``k`` is open (lockstep: awaited).

        The verdict is :func:`rvd.sim.stepping.command_verdict`'s (the compiled loop's too)."""
        u = np.array(u, dtype=float)
        code, i = command_verdict(int(k), int(stamp_ns), u, self.T_ns, self.lag, self.mode == "lockstep",
                                  self.state[k] == StepState.NONE, self._taken, self._taken_u, self._latest)
        if code == REPEAT:
            self.counters["repeated_commands"] += 1
            return Verdict.REPEAT
        if code != ACCEPT:
            self.last_reason = REASONS[code]
            self.refusals.count(self.last_reason)
            return Verdict.REFUSED
        self.counters["accepted_commands"] += 1
        i = int(i)
        self._taken[i] = True
        self._taken_u[i] = u
        self._latest = i
        self.watchdog.command()
        self.received[k] = 1
        if self.mode == "realtime":
            self._u_latest = u
            if in_window(i, k, self.lag):
                self.state[k] = StepState.ANSWERED
            else:
                self.counters["late_taken_commands"] += 1   # its step was over: held from now on
            return Verdict.TAKEN
        self.state[k] = StepState.ANSWERED
        self.watchdog.end_step()
        self._apply(k, u)
        return Verdict.APPLY

    def is_own(self, k: int, stamp_ns: int) -> bool:
        """True when a command of this stamp would be step k's own (for cycle-time statistics)."""
        i, rem = divmod(int(stamp_ns), self.T_ns)
        return rem == 0 and bool(in_window(i, int(k), self.lag))

    # --- ends of steps without an own command -------------------------------------------
    def lag_fill(self, k: int) -> np.ndarray:
        """One of the first D steps: zero wrench, no answer can exist yet."""
        self.state[k] = StepState.LAG_FILL
        return self._apply(k, np.zeros(6))

    def timeout(self, k: int) -> np.ndarray:
        """lockstep: no command for step k in time: timeout_policy for N - 1 steps in a row, then zero."""
        self.counters["timeouts"] += 1
        zero = self.watchdog.end_step()
        self.state[k] = StepState.WATCHDOG if zero else StepState.HELD
        hold = self.policy == "hold_last" and not zero
        return self._apply(k, self._u_last if hold else np.zeros(6))

    def tick(self, k: int) -> np.ndarray:
        """realtime: the end of step k on the wall clock; the newest command is held over it."""
        zero = self.watchdog.end_step()
        if zero:
            self.state[k] = StepState.WATCHDOG
        elif self.state[k] == StepState.NONE:
            self.state[k] = StepState.HELD
            self.counters["late_commands"] += 1
        return self._apply(k, np.zeros(6) if zero else self._u_latest)

    def _apply(self, k: int, u) -> np.ndarray:
        u, clipped = saturate(u, self.limits)             # the actuators' limits (scenario.actuator)
        if clipped.any():
            self.counters["clipped_commands"] += 1
        self.applied[k] = u
        self._u_last = u
        return u

    def wrench(self, k: int) -> np.ndarray:
        """The wrench applied over step k (after it ended)."""
        return self.applied[k]

    def values(self) -> dict:
        """Counters for a status or results file: the named counters, refusals per reason, the watchdog."""
        wd = self.watchdog
        out = dict(self.counters)
        out.update(self.refusals.values("refused_commands_"))
        out.update(watchdog_active=wd.active, watchdog_periods=wd.periods, steps_without_command=wd.streak,
                   watchdog_trips=wd.trips, watchdog_steps=wd.zero_steps, watchdog_releases=wd.releases,
                   command_lag_steps=self.lag)
        return out
