"""A design's blocks as python-control objects, and a chair model from python-control objects.

Every transfer function and state-space block of a drive-level design (:class:`chairpilot.runtime.artefact
.DriveDesign`) is available as a ``control.TransferFunction`` or ``control.StateSpace``
(:func:`to_control`), so the whole of python-control applies to it: Bode and Nyquist plots,
margins, step responses, interconnections. Continuous blocks have ``dt = 0``; discrete blocks
have ``dt = ts`` [s]. Inputs are the chair's two inputs [input units] (or the loop controllers'
outputs u_v, u_w for the compensator), outputs are v [m/s] and omega [rad/s].

=========  ======  ==========================================================================
block      kind    what it is
=========  ======  ==========================================================================
``G0``     TF 2x2  the nominal chair (the model's plant, paper 4.1)
``D``      TF 2x2  the triangular decoupler [[1, d12], [0, 1]] (paper 4.2)
``P0``     TF 2x2  G0 D = [[p11, 0], [P0_21, P0_22]], lower triangular (paper 4.3; P0_22 exact)
``V``      TF 2x2  the precompensator [[1, 0], [c, 1]] (paper 4.4)
``P_D``    TF 2x2  the decoupled loops diag(p11, p22) (paper 4.5; p22 reduced)
``K_s``    TF 2x2  the continuous compensator K = D V
``K``      SS 2x2  the discrete compensator the runtime runs (its method, ``dt = ts``)
``G0_z``   SS 2x2  the chair behind its zero-order hold, sampled exactly (``dt = ts``)
``d12``    TF      the decoupler entry; ``c``: the precompensator entry
``p11``    TF      the v loop P_D11 = g11; ``p22``: the omega loop P_D22 (reduced)
``P_v``    TF      the v loop sampled: the artefact's ``discrete.v`` (``dt = ts``)
``P_w``    TF      the omega loop sampled: ``discrete.w``
``P_D_z``  TF 2x2  diag(P_v, P_w)
``C_v``    TF      the v loop's incremental PID (``controller``), ``C_w`` the omega loop's
``L_v``    TF      the open v loop C_v P_v (``dt = ts``), ``L_w`` the open omega loop
=========  ======  ==========================================================================

The controllers of ``C_*`` and ``L_*``: ``controller="pid"`` the design's PID pair,
``"nn"`` the neural pair linearised at zero error (its equivalent incremental PID),
``"reference_pi"`` the PI pair the design stage uses to choose the compensator's
discretisation (present in every design); ``None`` (the default) the PID pair when the design
is trained, else the reference PI pair.

:func:`model_from_control` goes the other way: a 2x2 continuous ``control.TransferFunction``
(or ``StateSpace``) becomes a validated :class:`chairpilot.runtime.model.ChairModel`, checked by the same
loader as a model file (:func:`chairpilot.runtime.model.parse_model`), with the other sections from a base
model. :func:`model_text` writes any model as model-file text.

Examples
--------
A Bode/margin analysis of a design is three lines from the artefact (here the paper's chair's
design, derived in memory; ``chairpilot.load_design("build/design.json")`` reads one from a
file):

>>> import control
>>> from chairpilot import api
>>> design = api.paper_design()
>>> gm, pm, wcg, wcp = control.margin(to_control(design, "L_v"))
>>> bool(gm > 2.0 and pm > 30.0)               # gain margin (absolute), phase margin [deg]
True
>>> control.bode_plot(to_control(design, "P_D"), plot=False)  # doctest: +SKIP
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from chairpilot.runtime.artefact import DriveDesign
from chairpilot.runtime.errors import ChairpilotError, ModelError
from chairpilot.runtime.lti import TransferFunction
from chairpilot.runtime.model import ChairModel, Plant, load_model, parse_model

from chairpilot.design.derivation.rational import cancel_common

__all__ = ["BLOCKS", "CONTROLLERS", "to_control", "blocks", "controller_gains", "tf",
           "model_from_control", "plant_from_control", "model_text"]

#: every block :func:`to_control` knows, in the order of the module's table
BLOCKS = ("G0", "D", "P0", "V", "P_D", "K_s", "K", "G0_z", "d12", "c", "p11", "p22", "P_v",
          "P_w", "P_D_z", "C_v", "C_w", "L_v", "L_w")
#: the controllers of the ``C_*`` and ``L_*`` blocks
CONTROLLERS = ("pid", "nn", "reference_pi")

_ENTRIES = ("g11", "g12", "g21", "g22")
#: relative distance within which a pole and a zero of a state-space entry cancel (the shared
#: realisation of a transfer matrix leaves each entry with the other entries' poles, and the
#: roots of repeated factors are found to about the square root of the machine precision)
_SS_CANCEL_RTOL = 1e-5


def _control():
    import control

    return control


def tf(g: TransferFunction, dt: float | None = 0) -> Any:
    """A chairpilot transfer function as a SISO ``control.TransferFunction``.

    Parameters
    ----------
    g : chairpilot.runtime.lti.TransferFunction
        coefficients in descending powers of s (or of z, with ``dt``).
    dt : float or None
        0: continuous; a period [s]: discrete.

    Examples
    --------
    >>> from chairpilot.runtime.model import load_model
    >>> G = tf(load_model().plant.g11)
    >>> round(float(G.dcgain()), 3)
    1.4
    """
    return _control().tf(list(g.num), list(g.den), dt)


def _mimo(entries: Sequence[Sequence[TransferFunction]], dt: float | None = 0) -> Any:
    num = [[list(g.num) for g in row] for row in entries]
    den = [[list(g.den) for g in row] for row in entries]
    return _control().tf(num, den, dt)


_ONE = TransferFunction((1.0,), (1.0,))
_ZERO = TransferFunction((0.0,), (1.0,))


def _discrete(f: Any) -> TransferFunction:
    """The artefact's ``{b, a}`` (powers of z^-1) as a ratio in descending powers of z."""
    n = max(len(f.b), len(f.a))
    b = [float(x) for x in f.b] + [0.0] * (n - len(f.b))
    a = [float(x) for x in f.a] + [0.0] * (n - len(f.a))
    return TransferFunction(tuple(b), tuple(a))


def controller_gains(design: DriveDesign, controller: str | None = None
                     ) -> tuple[dict[str, float], dict[str, float]]:
    """The incremental-PID gains ``({kp, ki, kd} of v, of omega)`` of a controller of ``design``.

    Parameters
    ----------
    design : DriveDesign
    controller : {"pid", "nn", "reference_pi"} or None
        None: ``"pid"`` when the design is trained, else ``"reference_pi"``. ``"nn"`` is the
        neural pair linearised at zero error. kp [input units per m/s or per rad/s], ki [per
        s], kd [s].

    Raises
    ------
    ChairpilotError
        an unknown controller, or one the design does not have (naming the design).

    Examples
    --------
    >>> from chairpilot import api
    >>> gv, gw = controller_gains(api.paper_design(), "reference_pi")
    >>> sorted(gv)
    ['kd', 'ki', 'kp']
    """
    name = controller or ("pid" if design.pid is not None else "reference_pi")
    if name not in CONTROLLERS:
        raise ChairpilotError(f"unknown controller {name!r} (expected one of "
                              f"{', '.join(CONTROLLERS)})")
    if name == "pid":
        if design.pid is None:
            raise ChairpilotError(f"{design.source}: has no 'pid' section; train the design "
                                  "first or use controller='reference_pi'")
        return tuple({k: float(getattr(g, k)) for k in ("kp", "ki", "kd")}  # type: ignore
                     for g in (design.pid.v, design.pid.w))
    if name == "nn":
        if design.nn is None:
            raise ChairpilotError(f"{design.source}: has no 'nn' section; train the design "
                                  "first")
        from chairpilot.design.control.evaluation import nn_equivalent_gains

        return tuple(nn_equivalent_gains(n.hidden, n.output, n.input_scale, design.ts)  # type: ignore
                     for n in (design.nn.v, design.nn.w))
    ref = design.verification.extras.get("reference_pi")
    if not isinstance(ref, Mapping) or "v" not in ref or "w" not in ref:
        raise ChairpilotError(f"{design.source}: verification.reference_pi is missing")
    return tuple({"kp": float(ref[k]["kp"]), "ki": float(ref[k]["ki"]),  # type: ignore
                  "kd": float(ref[k].get("kd", 0.0))} for k in ("v", "w"))


def _pid(gains: dict[str, float], ts: float) -> TransferFunction:
    """C(z) of du = kp (e - e1) + ki ts e + (kd / ts) (e - 2 e1 + e2), powers of z."""
    kp, ki, kd = gains["kp"], gains["ki"], gains["kd"]
    num = (kp + ki * ts + kd / ts, -(kp + 2.0 * kd / ts), kd / ts)
    return TransferFunction(num, (1.0, -1.0, 0.0))


def _compensator(design: DriveDesign) -> Any:
    k = design.compensator
    return _control().ss(np.asarray(k.A, float), np.asarray(k.B, float),
                         np.asarray(k.C, float), np.asarray(k.D, float), design.ts)


def _chair_zoh(design: DriveDesign) -> Any:
    from chairpilot.design.derivation.discretise import plant_zoh

    s = plant_zoh(design.plant, design.ts)
    return _control().ss(s.A, s.B, s.C, s.D, design.ts)


def _continuous_blocks(design: DriveDesign) -> dict[str, Any]:
    dec, pre, dd = design.decoupler, design.precompensator, design.decoupled
    g = design.plant
    p0_21 = dd.p0_21 if dd.p0_21 is not None else g.g21
    p0_22 = dd.p22_exact if dd.p22_exact is not None else dd.p22
    return {"G0": lambda: _mimo(g.entries),
            "D": lambda: _mimo([[_ONE, dec.d12], [_ZERO, _ONE]]),
            "P0": lambda: _mimo([[dd.p11, _ZERO], [p0_21, p0_22]]),
            "V": lambda: _mimo([[_ONE, _ZERO], [pre.c, _ONE]]),
            "P_D": lambda: _mimo([[dd.p11, _ZERO], [_ZERO, dd.p22]]),
            "K_s": lambda: _mimo([[_ONE, dec.d12], [_ZERO, _ONE]])
            * _mimo([[_ONE, _ZERO], [pre.c, _ONE]]),
            "d12": lambda: tf(dec.d12), "c": lambda: tf(pre.c),
            "p11": lambda: tf(dd.p11), "p22": lambda: tf(dd.p22)}


def to_control(design: DriveDesign, block: str, *, controller: str | None = None) -> Any:
    """One block of ``design`` as a python-control object (see the module's table).

    Parameters
    ----------
    design : DriveDesign
        from :func:`chairpilot.runtime.artefact.load_design` or :func:`chairpilot.api.derive_design`.
    block : str
        one of :data:`BLOCKS`.
    controller : {"pid", "nn", "reference_pi"} or None
        the controller of the ``C_*`` and ``L_*`` blocks (see :func:`controller_gains`).

    Returns
    -------
    control.TransferFunction or control.StateSpace
        continuous (``dt = 0``) or discrete (``dt = design.ts`` [s]).

    Raises
    ------
    ChairpilotError
        an unknown block (the known ones listed) or a controller the design lacks.

    Examples
    --------
    >>> from chairpilot import api
    >>> d = api.paper_design()
    >>> K = to_control(d, "K")
    >>> K.ninputs, K.noutputs, K.dt == d.ts
    (2, 2, True)
    >>> P = to_control(d, "G0") * to_control(d, "K_s")   # G0 D V = P_D (up to cancellations)
    >>> abs(complex(P(1j)[0, 1])) < 1e-9
    True
    """
    ts = design.ts
    cont = _continuous_blocks(design)
    if block in cont:
        return cont[block]()
    if block == "K":
        return _compensator(design)
    if block == "G0_z":
        return _chair_zoh(design)
    pv, pw = _discrete(design.discrete_v), _discrete(design.discrete_w)
    if block == "P_v":
        return tf(pv, ts)
    if block == "P_w":
        return tf(pw, ts)
    if block == "P_D_z":
        return _mimo([[pv, _ZERO], [_ZERO, pw]], ts)
    if block in ("C_v", "C_w", "L_v", "L_w"):
        gains = controller_gains(design, controller)
        j = 0 if block.endswith("v") else 1
        c = tf(_pid(gains[j], ts), ts)
        return c if block.startswith("C") else c * tf((pv, pw)[j], ts)
    raise ChairpilotError(f"unknown block {block!r} of {design.source} (expected one of "
                          f"{', '.join(BLOCKS)})")


def blocks(design: DriveDesign, *, controller: str | None = None) -> dict[str, Any]:
    """Every block of :data:`BLOCKS` that ``design`` has, by name.

    The controller blocks are left out when ``controller`` names a controller the design does
    not have.

    Examples
    --------
    >>> from chairpilot import api
    >>> sorted(blocks(api.paper_design()))[:4]
    ['C_v', 'C_w', 'D', 'G0']
    """
    out = {}
    for name in BLOCKS:
        try:
            out[name] = to_control(design, name, controller=controller)
        except ChairpilotError:
            if name[:2] not in ("C_", "L_"):
                raise
    return out


# --------------------------------------------------------------------------- model from control

def _siso_coeffs(G: Any, i: int, j: int, where: str) -> tuple[list[float], list[float]]:
    num = np.atleast_1d(np.squeeze(np.asarray(G.num[i][j], dtype=float)))
    den = np.atleast_1d(np.squeeze(np.asarray(G.den[i][j], dtype=float)))
    if not (np.all(np.isfinite(num)) and np.all(np.isfinite(den))):
        raise ModelError(f"{where}: coefficients must be finite")
    return [float(x) for x in num], [float(x) for x in den]


def _ss_to_tf(G: Any) -> Any:
    """A MIMO state-space system as a transfer matrix, entry by entry (SISO conversions and
    pole-zero cancellation, so no MIMO realisation library is needed)."""
    control = _control()
    A, B, C, D = (np.asarray(m, dtype=float) for m in (G.A, G.B, G.C, G.D))
    num, den = [], []
    for i in range(G.noutputs):
        nrow, drow = [], []
        for j in range(G.ninputs):
            siso = control.ss2tf(control.ss(A, B[:, j:j + 1], C[i:i + 1, :], D[i:i + 1, j:j + 1],
                                            G.dt))
            n = np.atleast_1d(np.squeeze(np.asarray(siso.num[0][0], dtype=float)))
            d = np.atleast_1d(np.squeeze(np.asarray(siso.den[0][0], dtype=float)))
            n = np.where(np.abs(n) <= 1e-12 * max(float(np.max(np.abs(n))), 1e-300), 0.0, n)
            g = cancel_common(TransferFunction.from_coeffs(n, d), rtol=_SS_CANCEL_RTOL)
            nrow.append(list(g.num))
            drow.append(list(g.den))
        num.append(nrow)
        den.append(drow)
    return control.tf(num, den, G.dt)


def plant_from_control(G: Any, *, source: str = "<python-control>") -> Plant:
    """A 2x2 continuous python-control system as the chair's :class:`chairpilot.runtime.model.Plant`.

    Parameters
    ----------
    G : control.TransferFunction or control.StateSpace
        continuous (``dt`` 0), 2 inputs (the chair's) and 2 outputs (v [m/s], omega
        [rad/s]). A state-space system is converted entry by entry (``control.ss2tf``, then
        ``control.minreal`` cancels the pole-zero pairs of the shared realisation).
    source : str
        the name used in error messages.

    Raises
    ------
    ModelError
        not a python-control system, not 2x2, discrete, or non-finite (naming ``source``).

    Examples
    --------
    >>> import control
    >>> s = control.tf("s")
    >>> P = plant_from_control(control.tf([[[1.0], [0.1]], [[0.1], [2.0]]],
    ...                                   [[[1.0, 1.0], [1.0, 2.0]], [[1.0, 2.0], [1.0, 3.0]]]))
    >>> P.g22.dcgain()
    0.6666666666666666
    """
    control = _control()
    if isinstance(G, control.StateSpace):
        G = _ss_to_tf(G)
    if not isinstance(G, control.TransferFunction):
        raise ModelError(f"{source}: expected a control.TransferFunction or StateSpace, got "
                         f"{type(G).__name__}")
    if (G.noutputs, G.ninputs) != (2, 2):
        raise ModelError(f"{source}: the chair's plant is 2x2 (2 inputs -> v, omega), got "
                         f"{G.noutputs} outputs x {G.ninputs} inputs")
    if G.dt not in (0, None):
        raise ModelError(f"{source}: dt = {G.dt!r}: the plant must be continuous (dt = 0); "
                         "the sampling period goes into [sampling] ts")
    tfs = []
    for n, name in enumerate(_ENTRIES):
        num, den = _siso_coeffs(G, n // 2, n % 2, f"{source} {name}")
        tfs.append(TransferFunction.from_coeffs(num, den))
    return Plant(*tfs)


def _num(x: float) -> str:
    if isinstance(x, bool) or not math.isfinite(float(x)):
        raise ModelError(f"cannot write {x!r} into a model file")
    return repr(int(x)) if isinstance(x, int) else repr(float(x))


def _tf_line(name: str, g: TransferFunction) -> str:
    return (f"{name} = {{ num = [{', '.join(_num(v) for v in g.num)}], "
            f"den = [{', '.join(_num(v) for v in g.den)}] }}")


def _section(name: str, record: Any, keys: Sequence[str]) -> list[str]:
    lines = [f"[{name}]"]
    for k in keys:
        v = getattr(record, k)
        text = f"[{', '.join(_num(x) for x in v)}]" if isinstance(v, tuple) else _num(v)
        lines.append(f"{k} = {text}")
    return lines + [""]


def model_text(model: ChairModel) -> str:
    """The model file (TOML) of ``model``: every section, accepted by :func:`load_model`.

    Examples
    --------
    >>> from chairpilot.runtime.model import load_model
    >>> m = load_model()
    >>> parse_model(model_text(m)).plant == m.plant
    True
    """
    lines = ["# chairpilot model file", ""]
    if model.plant is not None:
        lines += ["[plant]"] + [_tf_line(n, g) for n, g in zip(_ENTRIES, model.plant.entries[0]
                                                                + model.plant.entries[1])]
        unc = model.uncertainty
        for bound in ("lower", "upper"):
            p = getattr(unc, bound)
            if p is not None:
                lines += ["", f"[plant.{bound}]"] + [
                    _tf_line(n, g) for n, g in zip(_ENTRIES, p.entries[0] + p.entries[1])]
        lines.append("")
    lines += _section("uncertainty", model.uncertainty, ("gain", "time_constant"))
    lines += ["[sampling]", f"ts = {_num(model.ts)}", ""]
    lines += _section("geometry", model.geometry, ("d_right", "d_left", "wheelbase",
                                                   "ticks_per_rev", "counter_bits"))
    lines += _section("tracker", model.tracker, ("kx", "ky", "ktheta"))
    lines += _section("limits", model.limits, ("v_max", "w_max", "a_max", "alpha_max",
                                               "jerk_max", "angular_jerk_max",
                                               "wheel_speed_max", "u_max"))
    lines += _section("footprint", model.footprint, ("width", "length", "axle_from_rear"))
    return "\n".join(lines)


def model_from_control(G: Any, *, base: ChairModel | None = None, ts: float | None = None,
                       uncertainty: tuple[float, float] | None = None,
                       lower: Any = None, upper: Any = None,
                       source: str = "<python-control>") -> ChairModel:
    """A chair model whose plant is the python-control system ``G``, validated as a file is.

    The model is written as model-file text (:func:`model_text`) and read back by the runtime's
    own loader (:func:`chairpilot.runtime.model.parse_model`), so every check of a model file applies:
    right-half-plane zeros of g11, implausible sampling, and so on.

    Parameters
    ----------
    G : control.TransferFunction or control.StateSpace
        the nominal chair G0: continuous, 2 inputs -> (v [m/s], omega [rad/s]).
    base : ChairModel, optional
        the model the other sections come from (geometry, tracker, limits, sampling,
        uncertainty); default the paper's chair.
    ts : float, optional
        sampling period [s] (default the base's).
    uncertainty : (gain, time_constant), optional
        relative ranges of the family (default the base's).
    lower, upper : control.TransferFunction, optional
        explicit bounds G1, G2 of the family (both or neither).
    source : str
        the name of the model in messages and provenance.

    Raises
    ------
    ModelError
        ``G`` is not a continuous 2x2 system, or the model file's loader refuses the model
        (the key and value named).

    Examples
    --------
    >>> import control
    >>> from chairpilot.runtime.model import load_model
    >>> paper = load_model()
    >>> G = control.tf([[[1.4], [0.125]], [[0.1], [1.8]]],
    ...                [[[0.18, 1.025, 1.0], [0.06, 0.55, 1.0]],
    ...                 [[0.07, 0.55, 1.0], [0.1, 0.7, 1.0]]])
    >>> m = model_from_control(G)
    >>> m.plant == paper.plant, m.geometry == paper.geometry
    (True, True)
    """
    from dataclasses import replace

    base = base if base is not None else load_model()
    plant = plant_from_control(G, source=source)
    if (lower is None) != (upper is None):
        raise ModelError(f"{source}: give both explicit bounds (lower, upper) or neither")
    unc = base.uncertainty
    if uncertainty is not None:
        unc = replace(unc, gain=float(uncertainty[0]), time_constant=float(uncertainty[1]))
    if lower is not None:
        unc = replace(unc, lower=plant_from_control(lower, source=f"{source} lower"),
                      upper=plant_from_control(upper, source=f"{source} upper"))
    model = replace(base, plant=plant, uncertainty=unc,
                    ts=float(ts) if ts is not None else base.ts)
    return parse_model(model_text(model), source=source)
