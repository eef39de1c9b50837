"""Distributions of a dispersion: what is drawn and how it is applied to the base value.

Scalar: ``uniform {low, high}``, ``normal {mean, std[, low, high]}`` (truncated where bounds are
given), ``loguniform {low, high}``, ``choice {values[, weights]}``. Vector: ``box {half_width}`` or
``box {low, high}`` (per axis), ``ball {radius}`` (uniform in the ball), ``shell {inner, outer}``
(uniform in the shell volume; inner = outer: on the sphere). Attitude: ``attitude {angle: <scalar
distribution> [rad]}``, a rotation by that angle about a uniformly random axis.

``mode``: ``value`` (the draw replaces the base, the default), ``offset`` (base + draw; an attitude
is composed onto the base attitude), ``scale`` (base x draw). A scalar distribution on a vector field
draws each element independently, or one value for all with ``common: true``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats

from rvd.dynamics.attitude import dcm_to_mrp, mrp_to_dcm
from rvd.params.scenario import ConfigError
from rvd.sim.estimator import rotvec_to_dcm

SCALAR = ("uniform", "normal", "loguniform", "choice")
VECTOR = ("box", "ball", "shell")
ARGS = {"uniform": ({"low", "high"}, set()), "normal": ({"mean", "std"}, {"low", "high"}),
        "loguniform": ({"low", "high"}, set()), "choice": ({"values"}, {"weights"}),
        "box": (set(), {"half_width", "low", "high"}), "ball": ({"radius"}, set()),
        "shell": ({"inner", "outer"}, set()), "attitude": ({"angle"}, set())}
MODES = ("value", "offset", "scale")
_PROBE = 1e300          # stands for an unbounded end of a support in the range check


@dataclass(frozen=True)
class Distribution:
    kind: str
    args: dict
    mode: str = "value"
    common: bool = False
    size: int | None = None           # vector length of the field
    angle: "Distribution | None" = None

    # --- drawing --------------------------------------------------------------------------
    def sample(self, rng: np.random.Generator, n: int = 1) -> np.ndarray:
        """n draws of a scalar distribution."""
        a = self.args
        if self.kind == "uniform":
            return rng.uniform(a["low"], a["high"], n)
        if self.kind == "normal":
            lo, hi = a.get("low", -np.inf), a.get("high", np.inf)
            if np.isinf(lo) and np.isinf(hi):
                return a["mean"] + a["std"] * rng.standard_normal(n)
            return stats.truncnorm.rvs(
                (lo - a["mean"]) / a["std"],
                (hi - a["mean"]) / a["std"],
                loc=a["mean"],
                scale=a["std"],
                size=n,
                random_state=rng,
            )
        if self.kind == "loguniform":
            return stats.loguniform.rvs(a["low"], a["high"], size=n, random_state=rng)
        raise AssertionError(self.kind)

    def draw(self, rng: np.random.Generator, base):
        """The parameter's value for one run (a float, int, str or list)."""
        if self.kind == "choice":
            vals = self.args["values"]
            i = int(rng.choice(len(vals), p=self.args.get("weights")))
            return (
                self._apply(base, vals[i]) if self.size is None else self._apply(base, [vals[i]] * self.size)
            )
        if self.kind == "attitude":
            axis = rng.standard_normal(3)
            axis /= np.linalg.norm(axis)
            phi = float(self.angle.sample(rng, 1)[0]) * axis
            delta = rotvec_to_dcm(phi)
            ref = mrp_to_dcm(np.asarray(base, float)) if self.mode == "offset" else np.eye(3)
            return [float(v) for v in dcm_to_mrp(delta @ ref)]
        if self.kind in VECTOR:
            return self._apply(base, self._vector(rng))
        if self.size is None:
            return self._apply(base, float(self.sample(rng, 1)[0]))
        v = self.sample(rng, 1 if self.common else self.size)
        return self._apply(base, [float(v[0])] * self.size if self.common else [float(x) for x in v])

    def _vector(self, rng) -> list:
        a, n = self.args, self.size
        if self.kind == "box":
            return [float(x) for x in rng.uniform(a["low"], a["high"])]
        d = rng.standard_normal(n)
        d /= np.linalg.norm(d)
        u = rng.uniform()
        if self.kind == "ball":
            r = a["radius"] * u ** (1.0 / n)
        else:
            r = (a["inner"] ** n + u * (a["outer"] ** n - a["inner"] ** n)) ** (1.0 / n)
        return [float(x) for x in r * d]

    def _apply(self, base, v):
        if self.mode == "value":
            return v
        if isinstance(v, list):
            return [float(b + x) if self.mode == "offset" else float(b * x) for b, x in zip(base, v)]
        return float(base + v) if self.mode == "offset" else float(base * v)

    # --- the range check --------------------------------------------------------------------
    def support(self):
        """(low, high) per element of what is drawn (before the mode), inf where unbounded."""
        a = self.args
        if self.kind in ("uniform", "loguniform"):
            return a["low"], a["high"]
        if self.kind == "normal":
            return a.get("low", -np.inf), a.get("high", np.inf)
        if self.kind == "box":
            return np.asarray(a["low"]), np.asarray(a["high"])
        if self.kind == "ball":
            return -a["radius"], a["radius"]
        if self.kind == "shell":
            return -a["outer"], a["outer"]
        raise AssertionError(self.kind)

    def extremes(self, base):
        """(label, value) at the ends of the support (an unbounded end probed with +-1e300)."""
        if self.kind == "attitude":
            return []  # every rotation is a valid attitude
        if self.kind == "choice":
            return [
                (f"value {v!r}", self._apply(base, v if self.size is None else [v] * self.size))
                for v in self.args["values"]
            ]
        lo, hi = self.support()
        out = []
        for label, end in (("lowest value", lo), ("highest value", hi)):
            e = np.where(np.isfinite(end), end, np.sign(end) * _PROBE)
            unbounded = not np.all(np.isfinite(end))
            v = [float(x) for x in np.broadcast_to(e, (self.size,))] if self.size is not None else float(e)
            out.append((("unbounded " if unbounded else "") + label, self._apply(base, v)))
        return out


def parse_distribution(spec, name: str, size: int | None, kind: str) -> Distribution:
    """A :class:`Distribution` from its YAML mapping; ConfigError naming ``name`` on anything wrong.

    ``size``: the field's vector length (None: scalar); ``kind``: ``num``, ``int`` or ``str``.
    """
    if not isinstance(spec, dict) or "dist" not in spec:
        raise ConfigError(f"{name}: expected a mapping with 'dist' ({', '.join(ARGS)})")
    dist = spec["dist"]
    if dist not in ARGS:
        raise ConfigError(f"{name}: unknown dist {dist!r} (known: {', '.join(ARGS)})")
    mode = spec.get("mode", "value")
    if mode not in MODES:
        raise ConfigError(f"{name}: mode: must be one of {', '.join(MODES)}, got {mode!r}")
    common = spec.get("common", False)
    if not isinstance(common, bool):
        raise ConfigError(f"{name}: common: expected true or false, got {common!r}")
    need, opt = ARGS[dist]
    args = {k: v for k, v in spec.items() if k not in ("dist", "mode", "common")}
    missing, unknown = need - set(args), set(args) - need - opt
    if missing:
        raise ConfigError(f"{name}: dist {dist} needs {', '.join(sorted(missing))}")
    if unknown:
        raise ConfigError(
            f"{name}: dist {dist}: unknown argument {sorted(unknown)[0]!r} "
            f"(takes {', '.join(sorted(need | opt))})"
        )
    if kind == "str" and dist != "choice":
        raise ConfigError(f"{name}: a text parameter takes dist: choice only")
    if kind == "int" and (dist != "choice" or mode != "value"):
        raise ConfigError(f"{name}: an integer parameter takes dist: choice (mode value) only")
    if dist in VECTOR and size is None:
        raise ConfigError(f"{name}: dist {dist} needs a vector parameter")
    if dist == "attitude":
        if mode == "scale":
            raise ConfigError(f"{name}: dist attitude: mode must be value or offset")
        angle = parse_distribution(args["angle"], f"{name}.angle", None, "num")
        if angle.kind == "choice" or angle.mode != "value":
            raise ConfigError(f"{name}.angle: a scalar distribution (uniform, normal, loguniform) in radians")
        return Distribution(dist, {}, mode, size=size, angle=angle)
    if dist == "choice":
        return _choice(args, name, mode, size, kind)
    args = {k: _num_or_vec(v, f"{name}.{k}", size if dist == "box" else None) for k, v in args.items()}
    _check_args(dist, args, name, size)
    if dist == "box":
        if "half_width" in args:
            if set(args) != {"half_width"}:
                raise ConfigError(f"{name}: dist box takes half_width or low and high, not both")
            hw = np.broadcast_to(args["half_width"], (size,)).astype(float)
            args = {"low": -hw, "high": hw}
        elif set(args) != {"low", "high"}:
            raise ConfigError(f"{name}: dist box needs half_width, or low and high")
        lo, hi = (np.broadcast_to(args[k], (size,)).astype(float) for k in ("low", "high"))
        if not np.all(lo < hi):
            raise ConfigError(f"{name}: dist box needs low < high on every axis")
        args = {"low": lo, "high": hi}
    return Distribution(dist, args, mode, common, size)


def _check_args(dist, a, name, size):
    def pos(k):
        if not np.all(np.asarray(a[k]) > 0):
            raise ConfigError(f"{name}: {k} must be > 0, got {a[k]!r}")

    if dist in ("uniform", "loguniform") and not a["low"] < a["high"]:
        raise ConfigError(f"{name}: dist {dist} needs low < high, got {a['low']!r}, {a['high']!r}")
    if dist == "loguniform":
        pos("low")
    if dist == "normal":
        pos("std")
        if "low" in a and "high" in a and not a["low"] < a["high"]:
            raise ConfigError(f"{name}: a truncated normal needs low < high")
    if dist == "box" and "half_width" in a:
        pos("half_width")
    if dist == "ball":
        pos("radius")
    if dist == "shell":
        if not 0 <= a["inner"] <= a["outer"] or not a["outer"] > 0:
            raise ConfigError(f"{name}: dist shell needs 0 <= inner <= outer, outer > 0")


def _choice(args, name, mode, size, kind) -> Distribution:
    vals = args["values"]
    if not isinstance(vals, list) or not vals:
        raise ConfigError(f"{name}: dist choice needs a non-empty list of values")
    for v in vals:
        ok = (
            isinstance(v, (str, int))
            if kind == "str"
            else (isinstance(v, int) and not isinstance(v, bool) if kind == "int" else _is_number(v))
        )
        if not ok:
            raise ConfigError(f"{name}: choice value {v!r} does not fit this parameter ({kind})")
    if kind == "str":
        vals = [str(v) for v in vals]
    w = args.get("weights")
    if w is not None:
        if (
            not isinstance(w, list)
            or len(w) != len(vals)
            or not all(_is_number(x) and x >= 0 for x in w)
            or not sum(w) > 0
        ):
            raise ConfigError(f"{name}: weights: {len(vals)} non-negative numbers, not all zero")
        w = [x / sum(w) for x in w]
    return Distribution("choice", {"values": vals, "weights": w}, mode, size=size)


def _num_or_vec(v, name, size):
    if _is_number(v) and math.isfinite(v):
        return float(v)
    if (
        size is not None
        and isinstance(v, list)
        and len(v) == size
        and all(_is_number(x) and math.isfinite(x) for x in v)
    ):
        return np.array(v, dtype=float)
    raise ConfigError(f"{name}: expected a finite number{f' or a list of {size}' if size else ''}, got {v!r}")


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)
