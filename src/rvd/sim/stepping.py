"""The step rules of the lockstep loop, once: which command serves a step, and what a step without one gets.

Every loop calls these functions: :class:`rvd.sim.arbiter.CommandArbiter` (the plant node over
DDS, and the Python loop :func:`rvd.sim.closed_loop.run_closed_loop_estimated`) and the
compiled kernel :func:`rvd.sim.compiled.run_steps`. They are numba functions, so the kernel
calls them without leaving machine code and the arbiter calls the very same code from Python.

Stamps are integer nanoseconds; the command of step k is stamped t_k = k T. With a command lag
of D steps (the estimator's transport delay), a command stamped t_i with k - D <= i <= k may
serve step k: the newest not yet taken (:func:`command_verdict`). A step that ends without one
counts towards the watchdog (:func:`watchdog_step`): the timeout policy for N - 1 steps in a row,
then the zero wrench until a command returns. The first D steps of a run get the zero wrench at
once: no answer can exist yet (:func:`lag_steps`, :func:`check_lag`).
"""
from __future__ import annotations

import numpy as np
from numba import njit

# what becomes of an offered command (command_verdict); REASONS names the refusals
ACCEPT, REPEAT, NON_FINITE, OFF_GRID, FUTURE, CONFLICT, STALE = range(7)
REASONS = {NON_FINITE: "non_finite", OFF_GRID: "off_grid", FUTURE: "future", CONFLICT: "conflict",
           STALE: "stale"}


@njit(cache=True)
def in_window(i, k, lag):
    """The stamp index i may serve step k: k - D <= i <= k (D = ``lag``)."""
    return k - lag <= i <= k


@njit(cache=True)
def command_verdict(k, stamp_ns, u, period_ns, lag, lockstep, step_open, taken, taken_u, latest):
    """The verdict on a command ``u`` (6,) stamped ``stamp_ns`` offered while step ``k`` is open.

    ``taken`` (K + 1,) bool and ``taken_u`` (K + 1, 6): the stamps already taken and their
    commands; ``latest``: the newest stamp index taken (-1: none); ``step_open``: step k has no
    command yet (lockstep). Returns (verdict, stamp index): ACCEPT, REPEAT (the command already
    taken for its stamp, again: benign), or a refusal: NON_FINITE, OFF_GRID (no step's stamp),
    FUTURE (a step not reached), CONFLICT (another command for a stamp taken: a second source),
    STALE (older than the window, or than a command taken).
    """
    for j in range(6):
        if not np.isfinite(u[j]):
            return NON_FINITE, -1
    if stamp_ns < 0 or stamp_ns % period_ns != 0:
        return OFF_GRID, -1
    i = stamp_ns // period_ns
    if i > k:
        return FUTURE, i
    if taken[i]:
        for j in range(6):
            if taken_u[i, j] != u[j]:
                return CONFLICT, i
        return REPEAT, i
    if i <= latest:
        return STALE, i
    if lockstep and not (in_window(i, k, lag) and step_open):
        return STALE, i
    return ACCEPT, i


@njit(cache=True)
def watchdog_step(streak, fresh, periods):
    """The end of a step: (steps in a row without a fresh command, zero wrench over this step?).

    ``fresh``: a fresh valid command arrived during the step (it resets the streak); the zero
    wrench from the ``periods``-th step in a row without one on.
    """
    if fresh:
        return 0, False
    streak += 1
    return streak, streak >= periods


def lag_steps(lag_s: float, period_s: float) -> int:
    """A lag [s] in whole control periods, rounded up (integer nanoseconds, as the stamps are).

    A transport delay of 0.3 s at T = 0.1 s is 3 steps; 0.05 s is 1 step (a sample stamped t_k
    is released with the first truth of stamp >= t_k + delay, see :class:`rvd.sim.estimator.EstimatorModel`).
    """
    lag_ns = int(round(float(lag_s) * 1e9))
    period_ns = int(round(float(period_s) * 1e9))
    if lag_ns < 0 or period_ns <= 0:
        raise ValueError(f"need lag >= 0 and period > 0, got {lag_s}, {period_s}")
    return -(-lag_ns // period_ns)


def check_lag(lag: int, steps: int, lag_s: float | None = None) -> int:
    """``lag`` if a command lag of that many steps leaves a run of ``steps`` steps something to answer.

    Raises ValueError naming ``command_lag_s`` otherwise (a lag of K steps or more answers nothing).
    """
    if not 0 <= lag < steps:
        given = f"{lag_s} s is {lag} control periods" if lag_s is not None else f"{lag} steps"
        raise ValueError(f"command_lag_s: {given}, not fewer than the {steps} steps of the run")
    return int(lag)


class CommandWatchdog:
    """No fresh valid command for N control periods -> the zero wrench, until commands return.

    The plant calls :meth:`command` for every fresh valid command and :meth:`end_step` once at
    the end of each control step (the rule: :func:`watchdog_step`); ``end_step`` returns True
    when the zero wrench must be applied over that step. The first fresh command releases it.
    """

    def __init__(self, periods: int):
        if int(periods) != periods or periods < 1:
            raise ValueError(f"watchdog periods must be an integer >= 1, got {periods!r}")
        self.periods = int(periods)
        self.streak = 0          # consecutive steps ended without a fresh command
        self.active = False      # zero wrench being applied
        self.trips = 0           # times it engaged
        self.zero_steps = 0      # steps over which it applied the zero wrench
        self.releases = 0        # times commands came back while it was engaged
        self._fresh = False

    def command(self) -> None:
        """A fresh valid command arrived: normal operation (releases the watchdog)."""
        self._fresh = True
        self.streak = 0
        if self.active:
            self.active = False
            self.releases += 1

    def end_step(self) -> bool:
        """End of a control step; True: apply the zero wrench over it."""
        streak, zero = watchdog_step(self.streak, self._fresh, self.periods)
        self.streak, self._fresh = int(streak), False
        if zero:
            if not self.active:
                self.active = True
                self.trips += 1
            self.zero_steps += 1
        return bool(zero)

    def would_zero(self) -> bool:
        """Would a step ending now without a command get the zero wrench?"""
        return bool(watchdog_step(self.streak, False, self.periods)[1])
