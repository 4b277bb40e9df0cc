"""The checks that every validated input of the project builds on: config fields (the
``check_*`` functions every config's ``__post_init__`` uses: ``EnvConfig``, ``ShieldConfig`` and
its groups, ``TrainConfig``), actions (the env's ``step``, its AEC form, the shield), and the env's
error types."""

from __future__ import annotations

import reprlib
import sys

import numpy as np

#: dtype kinds of arrays that are not numbers an action can be made of, and what to call them
_NOT_NUMBERS = {"b": "bool", "U": "string", "S": "bytes", "c": "complex", "M": "datetime64",
                "m": "timedelta64", "V": "structured (void)"}


class NonFiniteStateError(FloatingPointError):
    """The integration left the finite numbers (an unstable parameter set, dt or input bound);
    ``agents`` names the vessels whose state or barriers became NaN/inf."""

    def __init__(self, message: str, agents: list[str]) -> None:
        super().__init__(message)
        self.agents = agents


class ActionTypeError(TypeError, ValueError):
    """An action that is not numbers. A ``TypeError``, and a ``ValueError`` too, for callers
    written against the env's bad-action ``ValueError`` (as numpy's ``AxisError`` is both a
    ``ValueError`` and an ``IndexError``)."""


def is_real(value) -> bool:
    """A finite real number (int or float, numpy included; bool excluded)."""
    return (isinstance(value, (int, float, np.integer, np.floating))
            and not isinstance(value, bool) and bool(np.isfinite(value)))


def _range_text(low: float, high: float, low_open: bool, high_open: bool) -> str:
    if high == np.inf:
        return f"{'>' if low_open else '>='} {low:g}" if low > -np.inf else ""
    if low == -np.inf:
        return f"{'<' if high_open else '<='} {high:g}"
    return f"in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"


def _invalid(where: str, value, expected: str) -> ValueError:
    return ValueError(f"{where}={value!r}: expected {expected}")


def check_number(where: str, value, low: float = -np.inf, high: float = np.inf, *,
                 low_open: bool = False, high_open: bool = False, integer: bool = False,
                 expected: str | None = None) -> int | float:
    """``value`` as a Python ``float`` (``int`` with ``integer``) within ``[low, high]`` (ends
    open with ``low_open``/``high_open``); numpy scalars accepted, bools, NaN and inf rejected.
    Raises ``ValueError("Class.field=value: expected ...")`` naming ``where`` (the field, e.g.
    ``"ShieldConfig.goal.horizon"``), the value and ``expected`` (default: the kind and the
    range)."""
    if integer:
        ok = isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
    else:
        ok = is_real(value)
    inside = ok and not (value < low or (low_open and value == low) or value > high
                         or (high_open and value == high))
    if not inside:
        kind = "an integer" if integer else "a finite number"
        raise _invalid(where, value, expected or
                       f"{kind} {_range_text(low, high, low_open, high_open)}".rstrip())
    return int(value) if integer else float(value)


def check_positive(where: str, value, *, allow_zero: bool = False) -> float:
    """:func:`check_number` for a finite number ``> 0`` (``>= 0`` with ``allow_zero``)."""
    return check_number(where, value, 0.0, low_open=not allow_zero)


def check_int(where: str, value, low: int | None = None, high: int | None = None) -> int:
    """:func:`check_number` for an integer within ``[low, high]`` (either end may be None)."""
    return check_number(where, value, -np.inf if low is None else low,
                        np.inf if high is None else high, integer=True)


def check_bool(where: str, value) -> bool:
    """``value`` as a Python ``bool`` (numpy's included; 0/1 and strings rejected)."""
    if not isinstance(value, (bool, np.bool_)):
        raise _invalid(where, value, "a bool (True or False)")
    return bool(value)


def check_choice(where: str, value, choices) -> str:
    """``value`` where it is one of the strings ``choices``."""
    if not isinstance(value, str) or value not in choices:
        raise _invalid(where, value, f"one of {list(choices)}")
    return str(value)


def real_number(name: str, value, *, integer: bool = False) -> int | float:
    """``value`` as a Python ``int`` (``integer``) or ``float``, numpy scalars included; raises
    ``ValueError`` naming ``name`` for a bool, a non-number, NaN/inf or a non-integer."""
    kind = "an integer" if integer else "a finite number"
    if integer:
        if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
            return int(value)
    elif is_real(value):
        return float(value)
    raise ValueError(f"{name}={value!r} ({type(value).__name__}): expected {kind}")


def _not_numbers(agent: str, what: str) -> ActionTypeError:
    return ActionTypeError(f"action of {agent}: {what}; expected numbers (float or int)")


def _torch_to_numpy(agent: str, action):
    """A torch tensor as a numpy array (detached, on the CPU); torch is never imported here."""
    torch = sys.modules.get("torch")
    if torch is None or not isinstance(action, torch.Tensor):
        return action
    tensor = action.detach().cpu()
    if tensor.is_floating_point() and tensor.dtype not in (torch.float16, torch.float32,
                                                           torch.float64):
        tensor = tensor.double()  # bfloat16, float8: floats numpy has no dtype for
    try:
        return tensor.numpy()
    except (TypeError, RuntimeError) as err:
        raise _not_numbers(agent, f"torch tensor of dtype {action.dtype} ({err})") from None


def _from_objects(agent: str, value: np.ndarray) -> np.ndarray:
    """An object array holding Python ints only (too large for int64) as float64."""
    flat = value.reshape(-1).tolist()
    bad = [x for x in flat if not isinstance(x, int) or isinstance(x, bool)]
    if bad:
        raise _not_numbers(agent, f"object array holding {type(bad[0]).__name__} "
                                  f"{reprlib.repr(bad[0])}")
    try:
        return np.array([float(x) for x in flat]).reshape(value.shape)
    except OverflowError:
        digits = len(str(abs(max(flat, key=abs))))
        raise ValueError(f"action of {agent}: an integer of {digits} digits is too large for "
                         "float64; expected a value in [-1, 1]") from None


def _has_bool(action) -> bool:
    """A Python sequence (nested) with a bool in it (numpy would silently make it 0/1)."""
    if isinstance(action, (list, tuple)):
        return any(_has_bool(x) for x in action)
    return isinstance(action, (bool, np.bool_))


def action_array(agent: str, action, dim: int) -> np.ndarray:
    """One agent's action as a finite float64 array of shape ``(dim,)``, not yet clipped.

    Accepts numpy arrays, sequences and array-likes of float/int/uint dtype and torch tensors
    (detached, moved to the CPU). Raises :class:`ActionTypeError` (a ``TypeError``) for what is
    not numbers (bool, string, bytes, complex, datetime, objects, None) and ``ValueError`` for a
    wrong shape, NaN/inf and integers beyond float64; each message names ``agent`` and the
    problem.
    """
    action = _torch_to_numpy(agent, action)
    if action is None:
        raise _not_numbers(agent, "None")
    if isinstance(action, (str, bytes)):
        raise _not_numbers(agent, f"{reprlib.repr(action)} is a {type(action).__name__} "
                                  "(string/bytes)")
    try:
        value = np.asarray(action)
    except (TypeError, ValueError, OverflowError, RuntimeError) as err:  # (torch: RuntimeError)
        raise _not_numbers(agent, f"{reprlib.repr(action)} cannot be read as an array "
                                  f"({err})") from None
    kind = value.dtype.kind
    if kind in _NOT_NUMBERS:
        raise _not_numbers(agent, f"dtype {value.dtype} ({_NOT_NUMBERS[kind]})")
    if kind == "O":
        value = _from_objects(agent, value)
    elif kind not in "fiu":
        raise _not_numbers(agent, f"dtype {value.dtype}")
    elif _has_bool(action):
        raise _not_numbers(agent, f"{reprlib.repr(action)} holds a bool")
    if value.shape != (dim,):
        raise ValueError(f"action of {agent}: shape {value.shape}, expected ({dim},)")
    with np.errstate(over="ignore"):  # an overflow to inf is reported just below
        out = value.astype(np.float64)
    if not np.all(np.isfinite(out)):
        raise ValueError(f"action of {agent}: {reprlib.repr(out.tolist())} contains NaN or inf "
                         "(as float64); expected finite values")
    return out


_FAST_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))


def joint_action(actions: dict, agents: list[str], dim: int) -> tuple[np.ndarray, np.ndarray]:
    """A joint action ``{agent: array}`` of exactly ``agents`` as the clipped ``(N, dim)`` array
    and the per-agent count of clipped components; raises ``ValueError``/``TypeError`` naming
    the agent and the problem (:func:`action_array`)."""
    if not isinstance(actions, dict):
        raise ValueError(f"actions must be a dict agent -> array, got {type(actions).__name__}")
    unknown = set(actions) - set(agents)
    if unknown:
        raise ValueError(f"unknown agent(s) {sorted(map(str, unknown))}; "
                         f"expected keys {agents}")
    missing = [a for a in agents if a not in actions]
    if missing:
        raise ValueError(f"missing action for agent(s) {missing}")
    values = [actions[a] for a in agents]
    joint = None
    if all(type(v) is np.ndarray and v.dtype in _FAST_DTYPES and v.shape == (dim,)
           for v in values):  # the common case, checked at once
        joint = np.array(values, dtype=np.float64)
        if not np.isfinite(joint).all():
            joint = None
    if joint is None:
        joint = np.stack([action_array(a, v, dim) for a, v in zip(agents, values)])
    clipped = np.minimum(np.maximum(joint, -1.0), 1.0)
    return clipped, (clipped != joint).sum(axis=1)


def check_finite_step(states: np.ndarray, worst: np.ndarray, pairs: np.ndarray,
                      agents: list[str], time: float, dt: float, substeps: int,
                      vessel) -> None:
    """Raise :class:`NonFiniteStateError` naming the agents if a step's end ``states`` or its
    worst true barriers ``worst`` (stacked on ``pairs``, then ``h_R, h_phi, h_c`` per agent) left
    the finite numbers; the env's state is not yet touched."""
    if np.isfinite(states).all() and np.isfinite(worst).all():
        return
    n, p = len(agents), len(pairs)
    bad = ~np.isfinite(states).all(axis=1) | ~np.isfinite(worst[p:]).reshape(3, n).all(axis=0)
    bad[pairs[~np.isfinite(worst[:p])].ravel()] = True
    named = [a for a, b in zip(agents, bad) if b]
    raise NonFiniteStateError(
        f"the integration of the step from t={time:g} s left the finite numbers for "
        f"{named} (state or true barriers NaN/inf) with dt={dt:g}, "
        f"substeps={substeps} and {vessel!r}: the parameter set is "
        "numerically unstable at this step size (reduce dt, raise substeps or change the "
        "parameters); the env keeps its state from before the step", named)
