"""The bad-input contract, generated from the schema: every table and key, wrong values.

The keys are not listed here: :func:`magman.scenario.file_keys` walks the
dataclasses' declarations (:mod:`magman.schema`), so a table or key added later
is covered as soon as it is declared.  For each key hypothesis draws values that
the declaration forbids (wrong types, NaN and infinities, out of the hard range,
implausible, tables for values and values for tables, wrong list lengths,
unknown choices) and checks the contract: a ParameterError whose message names
the dotted key; and through ``magman simulate FILE`` exit code 2, one line on
stderr, no traceback, nothing written into ``--out``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import math
import tempfile
import types
import typing
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from magman.cli import main
from magman.params import ParameterError
from magman.scenario import file_keys, scenario_from_dict
from magman.schema import Key, Spec, build, check_value, key, validate

KEYS = list(file_keys())


def _kind(k: Key) -> str:
    return k.context.get("controller", {}).get("kind", "")


def _id(k: Key) -> str:
    return f"{k.dotted}[{_kind(k)}]" if _kind(k) else k.dotted


# -- strategies of wrong values --------------------------------------------------------------

_scalars = st.one_of(st.integers(-10**6, 10**6), st.floats(allow_nan=False, width=32),
                     st.text(max_size=6), st.booleans())
_tables = st.dictionaries(st.sampled_from(["a", "x", "kp"]), _scalars, min_size=1, max_size=2)
_nonfinite = st.sampled_from([math.nan, math.inf, -math.inf])


def _plain(tp: typing.Any) -> tuple[typing.Any, bool]:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return args[0], True
    return tp, False


def _out_of_range(spec: Spec, integer: bool) -> list[st.SearchStrategy]:
    """Numbers the hard range or the plausible interval forbid (finite)."""
    out: list[st.SearchStrategy] = []
    if integer:
        lo = spec.gt if spec.gt is not None else (spec.ge - 1 if spec.ge is not None else None)
        hi = spec.lt if spec.lt is not None else (spec.le + 1 if spec.le is not None else None)
        if lo is not None:
            out.append(st.integers(-2**62, int(lo)))
        if hi is not None and hi < 2**62:
            out.append(st.integers(int(hi), 2**62))
    else:
        if spec.gt is not None:
            out.append(st.floats(max_value=spec.gt, allow_nan=False, allow_infinity=False))
        if spec.ge is not None:
            out.append(st.floats(max_value=spec.ge, exclude_max=True, allow_nan=False,
                                 allow_infinity=False))
        if spec.lt is not None:
            out.append(st.floats(min_value=spec.lt, allow_nan=False, allow_infinity=False))
        if spec.le is not None:
            out.append(st.floats(min_value=spec.le, exclude_min=True, allow_nan=False,
                                 allow_infinity=False))
    if spec.plausible is not None:
        # Inside the hard range but outside the plausible interval (where there is room).
        lo, hi = spec.plausible
        h_lo = spec.gt if spec.gt is not None else spec.ge
        h_hi = spec.lt if spec.lt is not None else spec.le
        if lo is not None and (h_lo is None or h_lo < lo):
            out.append((st.integers(min_value=None if h_lo is None else int(h_lo),
                                    max_value=int(lo) - 1) if integer else
                        st.floats(min_value=h_lo, max_value=lo, exclude_max=True,
                                  exclude_min=h_lo is not None, allow_nan=False,
                                  allow_infinity=False)).filter(spec.in_range))
        if hi is not None and (h_hi is None or h_hi > hi):
            out.append((st.integers(min_value=int(hi) + 1,
                                    max_value=None if h_hi is None else int(h_hi))
                        if integer else
                        st.floats(min_value=hi, max_value=h_hi, exclude_min=True,
                                  exclude_max=h_hi is not None, allow_nan=False,
                                  allow_infinity=False)).filter(spec.in_range))
    return out


def wrong_kinds(tp: typing.Any, spec: Spec) -> list[st.SearchStrategy]:
    """One strategy per kind of value that a key of type ``tp`` declared by ``spec``
    must refuse (wrong type, non-finite, out of range, implausible, table, list...)."""
    tp, _ = _plain(tp)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):  # a value for a table
        return [_scalars, st.lists(_scalars, max_size=3)]
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        inner = dataclasses.replace(spec, min_items=None, max_items=None)
        good = _good(args[0], inner)
        n_lo = spec.min_items or (len(args) if args[-1] is not Ellipsis else 0)
        pad = st.lists(good, min_size=max(n_lo - 1, 0), max_size=max(n_lo - 1, 0))
        kinds = [_scalars, _tables]
        # a list with one wrong element (of every kind) among good ones
        kinds += [st.tuples(pad, bad).map(lambda t: [*t[0], t[1]])
                  for bad in wrong_kinds(args[0], inner)]
        if args[-1] is not Ellipsis:  # fixed length: one too many or one too few
            n = len(args)
            kinds.append(st.lists(_good(args[0], inner), min_size=n + 1, max_size=n + 2))
            if n > 1:
                kinds.append(st.lists(_good(args[0], inner), min_size=n - 1, max_size=n - 1))
        if spec.min_items:
            kinds.append(st.lists(good, max_size=spec.min_items - 1))
        if spec.max_items is not None:
            kinds.append(st.lists(good, min_size=spec.max_items + 1,
                                  max_size=spec.max_items + 2))
        return kinds
    common = [_tables, st.lists(_scalars, max_size=2)]
    if tp is bool:
        return [*common, st.integers(), st.floats(allow_nan=True), st.text(max_size=5)]
    if tp is str:
        allowed = spec.allowed()
        kinds = [*common, st.integers(), st.floats(allow_nan=False), st.booleans()]
        if allowed is not None:
            kinds.append(st.text(max_size=12).filter(lambda s: s not in allowed))
        return kinds
    if tp is int:
        kinds = [*common, st.text(max_size=5), st.booleans(), _nonfinite,
                 st.floats(allow_nan=False), *_out_of_range(spec, integer=True)]
        if spec.multiple_of is not None:  # in range and plausible, but not a multiple
            lo = int(spec.plausible[0] if spec.plausible else spec.ge or 0)
            hi = int(spec.plausible[1] if spec.plausible else lo + 100)
            kinds.append(st.integers(lo, hi).filter(lambda v: v % spec.multiple_of != 0)
                         .filter(spec.in_range))
        return kinds
    if tp is float:
        return [*common, st.text(max_size=5), st.booleans(), _nonfinite,
                *_out_of_range(spec, integer=False)]
    raise AssertionError(f"no strategy for {tp}")


def wrong_values(tp: typing.Any, spec: Spec) -> st.SearchStrategy:
    """Any value that a key of type ``tp`` declared by ``spec`` must refuse."""
    return st.one_of(*wrong_kinds(tp, spec))


def _good(tp: typing.Any, spec: Spec) -> st.SearchStrategy:
    """A valid value (to surround a wrong element of a list)."""
    tp, _ = _plain(tp)
    if typing.get_origin(tp) is tuple:
        return st.tuples(*(_good(a, spec) for a in typing.get_args(tp))).map(list)
    lo = next((v for v in (spec.gt, spec.ge) if v is not None), None)
    hi = next((v for v in (spec.lt, spec.le) if v is not None), None)
    if spec.plausible is not None:
        lo = spec.plausible[0] if spec.plausible[0] is not None else lo
        hi = spec.plausible[1] if spec.plausible[1] is not None else hi
    mid = 0.5 * (lo + hi) if lo is not None and hi is not None else (
        lo + 1.0 if lo is not None else (hi - 1.0 if hi is not None else 0.0))
    return st.just(float(mid)) if tp is float else st.just(0)


def _nest(k: Key, value: typing.Any) -> dict:
    data = json.loads(json.dumps(k.context))
    d = data
    for part in k.path[:-1]:
        d = d.setdefault(part, {})
    d[k.path[-1]] = value
    return data


# -- the contract on the parsed structure, for every key -------------------------------------


@pytest.mark.parametrize("k", KEYS, ids=_id)
@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_every_key_refuses_wrong_values_by_name(k, data):
    # Every kind of wrong value in every example, so that each kind is tried on each key.
    for i, kind in enumerate(wrong_kinds(k.type, k.spec)):
        value = data.draw(kind, label=f"{k.dotted} (kind {i})")
        with pytest.raises(ParameterError) as info:
            scenario_from_dict(_nest(k, value))
        msg = str(info.value)
        assert k.dotted in msg, msg
        assert "\n" not in msg


def test_the_walk_covers_every_table_and_key():
    dotted = {k.dotted for k in KEYS}
    for table in ("ball", "coils", "surface", "camera", "plant", "rates", "estimator",
                  "allocation", "sensor", "initial", "controller", "controller.pid_y"):
        assert table in dotted
    assert {"duration_s", "seed", "name", "model", "ball.preset", "controller.kind",
            "sensor.detector", "camera.noise_std_m", "initial.positions_m"} <= dotted
    kinds = {_kind(k) for k in KEYS if k.path[0] == "controller"}
    from magman.scenario import CONTROLLERS

    assert set(CONTROLLERS) <= kinds


# -- the same through the command line --------------------------------------------------------

def toml_value(v: typing.Any) -> str:
    """A value in TOML syntax (inline tables for dicts)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) \
            else repr(v)
    if isinstance(v, str):  # JSON's escapes are TOML's, but for astral characters and DEL
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def toml_document(data: dict) -> str:
    """A scenario dict as a TOML document (one ``key = value`` line per top-level entry)."""
    return "".join(f"{k} = {toml_value(v)}\n" for k, v in data.items())


def run_cli(args: list[str]) -> tuple[int, str, str]:
    """``magman.cli.main`` in-process with captured streams."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(args)
    return rc, out.getvalue(), err.getvalue()


def check_cli_contract(data: dict, needle: str) -> None:
    """``magman simulate`` on the file of ``data``: exit 2, one line naming ``needle``, no out."""
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "s.toml"
        f.write_text(toml_document(data))
        out = Path(tmp) / "out"
        rc, stdout, err = run_cli(["simulate", str(f), "--out", str(out), "--no-plots"])
        assert rc == 2, (data, rc, stdout, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0] and "Traceback" not in err, err
        assert not out.exists()


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_cli_refuses_wrong_values_with_one_line_and_writes_nothing(data):
    k = data.draw(st.sampled_from(KEYS), label="key")
    value = data.draw(wrong_values(k.type, k.spec), label=k.dotted)
    check_cli_contract(_nest(k, value), k.dotted)


# -- the schema module itself -------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class _Faults:
    """A table as another engineer would add it: declared fields only."""

    drop_probability: float = key(0.0, unit="-", ge=0.0, le=1.0)
    stuck_coil: int = key(-1, ge=-1, plausible=(-1, 256))
    mode: str = key("none", choices=("none", "drop"))
    delays_s: tuple[float, ...] = key((), unit="s", ge=0, plausible=(0, 1.0))

    def __post_init__(self) -> None:
        validate(self, "faults")


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_a_new_table_is_checked_by_its_declarations_alone(data):
    from magman.schema import walk

    k = data.draw(st.sampled_from(list(walk(_Faults, ("faults",)))))
    value = data.draw(wrong_values(k.type, k.spec))
    with pytest.raises(ParameterError, match=k.dotted.replace(".", r"\.")):
        build(_Faults, {k.path[-1]: value}, "faults")


def test_key_passes_its_options_to_the_spec_and_refuses_unknown_ones():
    f = key(0.5, unit="m", gt=0.0, plausible=(None, 2.0), hint="metres")
    assert f.default == 0.5
    assert f.metadata["magman.schema"] == Spec("m", gt=0.0, plausible=(None, 2.0),
                                               hint="metres")
    with pytest.raises(TypeError, match="'unti'"):
        key(1.0, unti="m")


def test_python_api_checks_ranges_but_not_plausibility():
    assert check_value(0.3, float, Spec("m", ge=0, plausible=(0, 0.01)), "x",
                       plausibility=False) == 0.3
    with pytest.raises(ParameterError, match="not plausible"):
        check_value(0.3, float, Spec("m", ge=0, plausible=(0, 0.01)), "x")
    with pytest.raises(ParameterError, match="faults.drop_probability"):
        _Faults(drop_probability=2.0)
    assert build(_Faults, {"delays_s": [0, 0.5]}, "faults").delays_s == (0.0, 0.5)


# -- sweep specs: valid specs, each spoiled once, through ``magman sweep`` ------------------------

from magman.sweep import metric_names  # noqa: E402

_SWEEP_GRID = {"plant.friction_b": [0.05, 0.1, 0.15], "plant.tilt_deg": [0.0, 0.5],
               "controller.pid_y.kp": [0.05, 0.065]}
_SWEEP_RANDOM = {"plant.coil_coefficient_factor": ("uniform", 0.8, 1.2),
                 "camera.latency_s": ("normal", 0.026, 0.002)}


@st.composite
def sweep_specs(draw, need_grid: bool = False, need_random: bool = False) -> dict:
    """A valid sweep spec: some grid keys, some random keys, metrics, success and marks."""
    grid = {k: v[:draw(st.integers(1, len(v)))]
            for k, v in _SWEEP_GRID.items() if draw(st.booleans())}
    if need_grid and not grid:
        grid = {"plant.friction_b": _SWEEP_GRID["plant.friction_b"]}
    rnd_keys = [k for k in _SWEEP_RANDOM if draw(st.booleans())]
    if need_random and not rnd_keys:
        rnd_keys = ["plant.coil_coefficient_factor"]
    metrics = draw(st.lists(st.sampled_from(["time_to_steady_s", "y_rms_m", "mean_activation",
                                             "collisions"]), min_size=1, max_size=3,
                            unique=True))
    spec: dict = {"scenario": "natural_oscillation", "duration_s": 0.3, "metrics": metrics,
                  "seed": draw(st.integers(0, 100)), "chunk_size": draw(st.integers(1, 50))}
    if grid:
        spec["grid"] = grid
    if rnd_keys:
        spec["random"] = {"n": draw(st.integers(1, 4)), "seed": draw(st.integers(0, 9)),
                          **{k: {_SWEEP_RANDOM[k][0]: list(_SWEEP_RANDOM[k][1:])}
                             for k in rnd_keys}}
    if draw(st.booleans()):
        spec["success"] = {"metric": draw(st.sampled_from(metrics)), "max": 10.0}
    swept = list(grid) + rnd_keys
    if swept and draw(st.booleans()):
        spec["marks"] = {k: 0.1 for k in swept[:draw(st.integers(1, len(swept)))]}
    return spec


_words = st.text(st.characters(min_codepoint=97, max_codepoint=122), min_size=1, max_size=8)
_non_numbers = st.one_of(_words, st.booleans(), st.lists(st.integers(0, 3), max_size=2),
                         st.sampled_from([math.nan, math.inf, -math.inf]))


SWEEP_RULES = ["metric", "success_metric", "success_bound", "empty_grid", "grid_key",
               "grid_value", "grid_empty_list", "duration", "seed", "chunk", "top_key",
               "scenario", "marks_key", "empty_random", "marks_value", "random_kind",
               "uniform_order", "normal_sigma", "random_n"]


@st.composite
def spoiled_sweep_specs(draw, rule: str) -> tuple[dict, str, str]:
    """(a valid spec with one entry spoiled by ``rule``, the key the error must name, its
    value's text)."""
    spec = draw(sweep_specs(need_grid=rule == "marks_value",
                            need_random=rule in ("random_kind", "uniform_order",
                                                 "normal_sigma", "random_n")))
    grid, rnd = spec.get("grid", {}), spec.get("random", {})
    if rule == "metric":
        bad = draw(_words.filter(lambda w: w not in metric_names()))
        spec["metrics"] = [*spec["metrics"], bad]
        return spec, "metrics", repr(bad)
    if rule == "success_metric":
        bad = draw(st.one_of(_words.filter(lambda w: w not in spec["metrics"]),
                             st.sampled_from([m for m in metric_names()
                                              if m not in spec["metrics"]])))
        spec["success"] = {"metric": bad, "max": 1.0}
        return spec, "success.metric", repr(bad)
    if rule == "success_bound":
        bad = draw(_non_numbers)
        spec["success"] = {"metric": spec["metrics"][0], "max": bad}
        return spec, "success.max", repr(bad)
    if rule == "empty_grid":
        spec["grid"] = {}
        return spec, "grid", "[grid]"
    if rule == "grid_key":
        key = draw(st.sampled_from(["plant.frictionb", "plant.friction", "contoller.pid_y.kp",
                                    "camera.latency"]))
        spec["grid"] = {**grid, key: [0.1]}
        return spec, key, "0.1"
    if rule == "grid_value":
        key = draw(st.sampled_from(sorted(_SWEEP_GRID)))
        bad = draw(st.one_of(_words, st.booleans(), st.just(-5.0) if "friction" in key else
                             st.just("x")))
        spec["grid"] = {**grid, key: [*_SWEEP_GRID[key][:1], bad]}
        spec.get("random", {}).pop(key, None)
        return spec, key, repr(bad)
    if rule == "grid_empty_list":
        key = draw(st.sampled_from(sorted(_SWEEP_GRID)))
        spec["grid"] = {**grid, key: []}
        return spec, key, "[]"
    if rule == "duration":
        bad = draw(st.one_of(_non_numbers, st.sampled_from([0.0, -1.0, 2e5])))
        spec["duration_s"] = bad
        return spec, "duration_s", repr(bad) if not isinstance(bad, float) else f"{bad:g}"
    if rule == "seed":
        bad = draw(st.one_of(st.integers(-100, -1), _words, st.just(1.5)))
        spec["seed"] = bad
        return spec, "seed", repr(bad)
    if rule == "chunk":
        bad = draw(st.one_of(st.integers(-5, 0), _words))
        spec["chunk_size"] = bad
        return spec, "chunk_size", repr(bad)
    if rule == "top_key":
        bad = draw(st.sampled_from(["metric", "durations", "grids", "sucess", "mark"]))
        spec[bad] = 1
        return spec, bad, repr(bad)
    if rule == "scenario":
        bad = draw(st.sampled_from(["natural_oscilation", "nope", "../x"]))
        spec["scenario"] = bad
        return spec, "scenario", repr(bad)
    if rule == "marks_key":
        bad = draw(st.sampled_from(["plant.frictionb", "ball.mass_kg", "plant.mass"]))
        spec["marks"] = {**spec.get("marks", {}), bad: 0.1}
        return spec, "marks", repr(bad)
    if rule == "marks_value":
        key = next(iter(grid))
        bad = draw(_non_numbers)
        spec["marks"] = {key: bad}
        return spec, "marks", repr(bad)
    if rule == "empty_random":
        spec["random"] = {"n": 3}
        return spec, "random", "{'n': 3}"
    key = next(k for k in rnd if k not in ("n", "seed"))
    if rule == "uniform_order":
        key = next(k for k in rnd if k in _SWEEP_RANDOM and _SWEEP_RANDOM[k][0] == "uniform") \
            if any(k in _SWEEP_RANDOM and _SWEEP_RANDOM[k][0] == "uniform" for k in rnd) \
            else key
    if rule == "random_kind":
        bad = draw(st.sampled_from(["beta", "gauss", "uniforms"]))
        rnd[key] = {bad: [0.1, 0.2]}
        return spec, key, repr(bad)
    if rule == "uniform_order":
        rnd[key] = {"uniform": [1.2, 0.8]}
        return spec, key, "[1.2, 0.8]"
    if rule == "normal_sigma":
        rnd[key] = {"normal": [0.026, -0.01]}
        return spec, key, "-0.01"
    bad = draw(st.one_of(st.integers(-9, 0), _words))
    rnd["n"] = bad
    return spec, "random.n", repr(bad)


def sweep_toml(spec: dict) -> str:
    """A sweep spec as TOML: tables for grid and random, quoted dotted keys."""
    def val(v):
        if isinstance(v, dict):
            return "{" + ", ".join(f"{json.dumps(k)} = {val(x)}" for k, x in v.items()) + "}"
        return toml_value(v)

    lines = [f"{k} = {val(v)}" for k, v in spec.items() if k not in ("grid", "random")]
    for table in ("grid", "random"):
        if table in spec:
            lines.append(f"[{table}]")
            lines += [f"{json.dumps(k)} = {val(v)}" for k, v in spec[table].items()]
    return "\n".join(lines) + "\n"


@settings(max_examples=20, deadline=None)
@given(spec=sweep_specs())
def test_valid_sweep_specs_parse(spec):
    from magman.sweep import parse_spec

    s = parse_spec(tomllib_loads(sweep_toml(spec)))
    assert s.n_points >= 1 and list(s.metrics) == spec["metrics"]


def tomllib_loads(text: str) -> dict:
    import tomllib

    return tomllib.loads(text)


@pytest.mark.parametrize("rule", SWEEP_RULES)
@settings(max_examples=8, deadline=None)
@given(data=st.data())
def test_sweep_refuses_spoiled_specs_with_one_line_and_writes_nothing(rule, data):
    spec, needle, value = data.draw(spoiled_sweep_specs(rule), label=rule)
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "spec.toml"
        f.write_text(sweep_toml(spec))
        out = Path(tmp) / "out"
        rc, stdout, err = run_cli(["sweep", str(f), "--out", str(out), "--scheduler", "local"])
        lines = err.strip().splitlines()
        assert rc == 2 and len(lines) == 1 and "Traceback" not in err, (spec, rc, err)
        assert needle in lines[0] and value in lines[0], (spec, needle, value, lines[0])
        assert sorted(p.name for p in Path(tmp).iterdir()) == ["spec.toml"]
