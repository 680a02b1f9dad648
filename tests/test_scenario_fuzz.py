"""Property tests: whatever bytes, YAML or `--set` text `run`, `sweep` and `render` get, the answer is either a
valid scenario going on to its trial or ONE line on stderr naming the file or override, exit status 2 and nothing
written; never a traceback.

Valid input reaches the command's trial runner, which is stubbed here (these tests are about the bad-input path):
the real commands run end to end in test_sweep.py and test_rendering.py. Every bad input is first given to the
loader (`load_scenario`, or `plan_sweep` for `sweep`) and the CLI must print exactly that loader's error.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
from datetime import timedelta
from pathlib import Path
from types import SimpleNamespace

import pytest
import yaml

pytest.importorskip("hypothesis")

from hypothesis import HealthCheck, event, given, settings  # noqa: E402
from hypothesis.control import currently_in_test_context  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from wiper_sim import config  # noqa: E402
from wiper_sim.cli import main  # noqa: E402
from wiper_sim.config import ScenarioError, load_scenario, schema_keys  # noqa: E402
from wiper_sim.config.loading import _base_type  # noqa: E402
from wiper_sim.sweep import plan_sweep  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
MIRROR = REPO / "scenarios" / "paper_mirror.yaml"
COMMANDS = ("run", "sweep", "render")
KEYS = schema_keys()


def fuzz(n: int):
    """Reproducible (derandomized, no example database) and small enough to keep the file well under a minute."""
    return settings(max_examples=n, deadline=timedelta(seconds=5), derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


# --------------------------------------------------------------------------------------------- the check


@pytest.fixture(scope="module", autouse=True)
def stub_trials():
    """Valid scenarios reach the trial runners; these stand in for them (no simulation, nothing rendered)."""
    import wiper_sim.app.render
    import wiper_sim.app.twin
    import wiper_sim.report.pictures
    import wiper_sim.sweep

    def run_sweep(plan, out, **_):
        n = len(plan.trials)
        overall = {"n_ok": n, "n_failed": 0, "rmse_azimuth_deg": None, "rmse_normal_deg": None,
                   "counts_by_status": {"ok": n, "failed": 0, "timeout": 0, "crashed": 0}}
        return SimpleNamespace(n_planned=len(plan.trials), n_skipped=0, n_ran=len(plan.trials), out=out,
                               summary={"overall": overall, "missing": []})

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(wiper_sim.app.twin, "run_trial", lambda scenario, **_: SimpleNamespace(record={"status": "ok"}))
        mp.setattr(wiper_sim.report.pictures, "trial_pictures", lambda outcome, out: [])
        mp.setattr(wiper_sim.app.render, "render_views", lambda scenario, out: [])
        mp.setattr(wiper_sim.sweep, "run_sweep", run_sweep)
        yield


def _loader_error(command: str, path: Path, sets: list[str]) -> ScenarioError | None:
    """What the loader says of this input: its ScenarioError, or None for a valid scenario (anything else
    escapes and fails the test: that is a bug the fuzzing found)."""
    try:
        if command == "sweep":
            plan_sweep(path, sets)
        else:
            load_scenario(path, sets)
    except ScenarioError as exc:
        return exc
    return None


def check_cli(capsys, command: str, path: Path, sets: list[str] = ()) -> str | None:
    """Run `wiper-sim COMMAND PATH --out TMP --set=...` in process. A valid scenario: exit 0 or 1. Bad input:
    exit 2, the loader's error as the one line on stderr, nothing on stdout, no output folder. Returns the line."""
    sets = list(sets)
    expected = _loader_error(command, path, sets)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        argv = [command, str(path), "--out", str(out), *(["--quiet"] if command != "render" else []),
                *(f"--set={s}" for s in sets)]
        capsys.readouterr()
        rc = main(argv)
        captured = capsys.readouterr()
        if currently_in_test_context():  # --hypothesis-show-statistics: how often each path was taken
            event(f"{command}: {'valid, ran' if expected is None else 'bad input, exit 2'}")
        if expected is None:
            assert rc in (0, 1), (argv, rc, captured.err)
            return None
        assert rc == 2, (argv, rc)
        lines = captured.err.splitlines()
        assert lines == [f"wiper-sim: {expected}"], (argv, captured.err)
        assert len(lines[0]) < 2000 and captured.out == ""
        assert not out.exists()
        return lines[0]


def write(directory: Path, content: bytes | str, name: str = "scenario.yaml") -> Path:
    path = Path(directory) / name
    path.write_bytes(content.encode("utf-8") if isinstance(content, str) else content)
    return path


# --------------------------------------------------------------------------------------------- strategies


HASHABLE = st.one_of(st.none(), st.booleans(), st.integers(), st.floats(), st.text(max_size=12))
SCALARS = st.one_of(HASHABLE, st.integers(min_value=10**300, max_value=10**1200), st.dates(), st.datetimes(),
                    st.binary(max_size=8), st.floats(allow_nan=True, allow_infinity=True),
                    st.sampled_from(["", "~", "null", "yes", "0x1f", "1e400", "-.inf", ".nan", "2001-02-30",
                                     "\x00", "a\nb", "\u2028", "\ud7ff", "/", "..", "scenarios"]))
TREES = st.recursive(SCALARS, lambda kids: st.one_of(st.lists(kids, max_size=4),
                                                     st.dictionaries(HASHABLE, kids, max_size=4)), max_leaves=16)
EXTENDS = st.sampled_from(["", ".", "..", "/", "/dev/null", "/dev/zero", "nope.yaml", "scenario.yaml", "a\x00b",
                           "x" * 300, str(MIRROR), str(REPO / "scenarios")])


def typed_value_for(key: str):
    """Values of a schema key's type and range (most of them valid)."""
    f = KEYS[key]
    meta = f.metadata
    kind, optional = _base_type(f.type)
    typed = []
    if optional:
        typed.append(st.none())
    if meta.get("choices"):
        typed.append(st.sampled_from(meta["choices"]))
    elif kind is bool:
        typed.append(st.booleans())
    elif kind is str:
        typed.append(st.text(max_size=30))
    elif kind in (int, float) and meta.get("lo") is not None and meta.get("hi") is not None:
        lo, hi = meta["lo"], meta["hi"]
        typed.append(st.integers(math.ceil(lo), math.floor(hi)) if kind is int
                     else st.floats(lo, hi, exclude_min=bool(meta.get("lo_open"))))
    return st.one_of(*typed)


def value_for(key: str):
    """Values for one schema key: anything at all, or one of its type and range."""
    return st.one_of(SCALARS, typed_value_for(key))


KEY = st.sampled_from(sorted(KEYS))
TYPED_ENTRY = KEY.flatmap(lambda k: st.tuples(st.just(k), typed_value_for(k)))
ENTRY = KEY.flatmap(lambda k: st.tuples(st.just(k), value_for(k)))
SWEEP = st.fixed_dictionaries({
    "grid": st.lists(KEY.flatmap(lambda k: st.tuples(st.just(k), st.lists(typed_value_for(k), min_size=1,
                                                                          max_size=3, unique_by=repr))),
                     min_size=1, max_size=2).map(dict),
}, optional={"list": st.lists(st.lists(ENTRY, max_size=2).map(dict), max_size=3)})


@st.composite
def scenario_docs(draw):
    """A YAML mapping of schema keys (nested as a file writes them) with random values, sometimes with an
    `extends`, a sweep, random extra keys or random subtrees in place of sections."""
    doc = config.nest(dict(draw(st.lists(TYPED_ENTRY, max_size=6)) + draw(st.lists(ENTRY, max_size=1))))
    if draw(st.booleans()):
        doc["sweep"] = draw(st.one_of(SWEEP, SWEEP, TREES))
    if draw(st.integers(0, 4)) == 0:
        doc["extends"] = draw(st.one_of(st.just(str(MIRROR)), EXTENDS, TREES))
    if draw(st.integers(0, 4)) == 0:
        doc[draw(st.one_of(HASHABLE, st.sampled_from(sorted(doc) or ["plate"])))] = draw(TREES)
    return doc


def dump(doc) -> str:
    return yaml.safe_dump(doc, sort_keys=False, allow_unicode=True, width=80)


@st.composite
def alias_docs(draw):
    """Anchors each holding `fan` aliases of the one before: a "billion laughs" when fan and levels are large."""
    fan, levels = draw(st.integers(1, 12)), draw(st.integers(1, 9))
    anchors = ["&a0 [" + ", ".join(["1"] * fan) + "]"]
    anchors += [f"&a{i} [" + ", ".join([f"*a{i - 1}"] * fan) + "]" for i in range(1, levels)]
    body = "[" + ", ".join(anchors) + "]"
    return draw(st.sampled_from([f"description: {body}\n", f"plate: {{material: {body}}}\n",
                                 f"sweep: {{grid: {{seed: {body}}}}}\n", f"seed: {body}\n",
                                 f"{body}\n", f"? {body}\n: 1\n"]))


@st.composite
def deep_docs(draw):
    """Nesting from shallow to far past MAX_DEPTH (PyYAML's composer recurses once per level)."""
    depth = draw(st.integers(0, 120))
    inner = draw(st.sampled_from(["[" * depth + "]" * depth, "{a: " * depth + "1" + "}" * depth,
                                  "- " * depth + "x"]))
    return draw(st.sampled_from([f"sweep: {inner}\n", f"plate: {inner}\n", f"{inner}\n"]))


def flow(value) -> str:
    return yaml.safe_dump(value, default_flow_style=True, width=10**9).removesuffix("...\n").strip()


TYPED_SET = TYPED_ENTRY.map(lambda kv: f"{kv[0]}={flow(kv[1])}")
SET_TEXT = st.one_of(
    TYPED_SET,
    st.text(max_size=40),
    st.tuples(KEY, st.text(max_size=40)).map("=".join),
    KEY.flatmap(lambda k: value_for(k).map(lambda v: f"{k}={flow(v)}")),
    KEY.flatmap(lambda k: TREES.map(lambda v: f"{k}={flow(v)}")),
    st.tuples(KEY, st.integers(0, 80)).map(lambda t: f"{t[0]}=" + "[" * t[1] + "]" * t[1]),
    st.tuples(KEY, alias_docs()).map(lambda t: f"{t[0]}={t[1].split(': ', 1)[-1]}"),
)


# --------------------------------------------------------------------------------------------- properties


@fuzz(150)
@given(command=st.sampled_from(COMMANDS), data=st.one_of(
    st.binary(max_size=3000),
    st.text(max_size=300).map(lambda t: t.encode("utf-8", "surrogatepass")),
    st.binary(max_size=200).map(lambda b: MIRROR.read_bytes() + b),
))
def test_any_bytes_as_the_scenario_file(capsys, command, data):
    with tempfile.TemporaryDirectory() as tmp:
        check_cli(capsys, command, write(tmp, data))


@fuzz(300)
@given(command=st.sampled_from(COMMANDS), doc=st.one_of(scenario_docs(), TREES))
def test_any_yaml_document(capsys, command, doc):
    with tempfile.TemporaryDirectory() as tmp:
        check_cli(capsys, command, write(tmp, dump(doc)))


@fuzz(100)
@given(command=st.sampled_from(COMMANDS), text=st.one_of(alias_docs(), deep_docs()))
def test_alias_bombs_and_deep_nesting(capsys, command, text):
    with tempfile.TemporaryDirectory() as tmp:
        check_cli(capsys, command, write(tmp, text))


@fuzz(300)
@given(command=st.sampled_from(COMMANDS),
       sets=st.tuples(st.lists(TYPED_SET, max_size=2), st.lists(SET_TEXT, max_size=1)).map(lambda t: t[0] + t[1]))
def test_any_set_override(capsys, command, sets):
    with tempfile.TemporaryDirectory() as tmp:
        path = write(tmp, f"extends: {MIRROR}\nsweep: {{grid: {{plate.azimuth_deg: [-10, 10]}}}}\n")
        check_cli(capsys, command, path, sets)


def _is_help(arg: str) -> bool:
    return arg.startswith("-h") or arg.startswith("--h")


@fuzz(100)
@given(args=st.lists(st.text(max_size=12).filter(lambda a: not _is_help(a)), min_size=1, max_size=3))
def test_keys_refuses_extra_arguments_as_argparse_does(capsys, args):
    capsys.readouterr()
    with pytest.raises(SystemExit) as info:
        main(["keys", *args])
    err = capsys.readouterr().err
    assert info.value.code == 2 and err.startswith("usage: wiper-sim") and "error: unrecognized arguments" in err


def test_keys_lists_every_key(capsys):
    assert main(["keys"]) == 0
    listed = [line.split()[0] for line in capsys.readouterr().out.splitlines()]
    assert listed == list(KEYS)


# --------------------------------------------------------------------------------------------- the root causes


DEEP = "[" * 5000 + "]" * 5000
LAUGHS = ("description: [&a [1,1,1,1,1,1,1,1,1,1], &b [*a,*a,*a,*a,*a,*a,*a,*a,*a,*a], "
          + ", ".join(f"&{c} [" + ",".join([f"*{p}"] * 10) + "]" for p, c in zip("bcdefgh", "cdefghi")) + "]\n")
CHAIN = "description: [&a0 " + "[" * 20 + "]" * 20 + ", " + ", ".join(
    f"&a{i} " + "[" * 20 + f"*a{i - 1}" + "]" * 20 for i in range(1, 4)) + "]\n"

FILES = {  # root cause: (scenario file bytes, what its one line must say)
    "bytes that are not UTF-8 (UnicodeDecodeError)": (b"name: caf\xe9\n",
                                                      "'byte 0xe9 at line 1, column 10': not UTF-8 text"),
    "a NUL byte (ReaderError: a two-line message)": (b"name: a\x00b\n",
                                                     "not valid YAML: character #x0000 is not allowed"),
    "a control character": (b"seed: 1\x1b\n", "line 1, column 8': not valid YAML: character #x001b"),
    "5000 nested lists (RecursionError in PyYAML's composer)": (DEEP, "nested deeper than 32 levels"),
    "nested mappings": ("{a: " * 3000 + "1" + "}" * 3000, "nested deeper than 32 levels"),
    "billion laughs (a 10^9-node value expanded by repr)": (LAUGHS, "more than 100000 nodes"),
    "aliases nesting past MAX_DEPTH": (CHAIN, "nested deeper than 32 levels once its aliases are expanded"),
    "an alias inside its own anchor": ("description: &a [*a]\n", "refers to the collection it is part of"),
    "a recursive mapping": ("plate: &p {material: *p}\n", "refers to the collection it is part of"),
    "a 5000-digit integer (ValueError from int())": ("seed: " + "9" * 5000 + "\n", "5000 characters is too large"),
    "a 20000-bit hex integer (ValueError from repr)": ("seed: 0x" + "f" * 5000 + "\n", "is too large to read"),
    "a 1000-digit integer is shown abbreviated": ("seed: " + "9" * 1000 + "\n", "seed = 9999999999999999"),
    "an integer beyond float range (OverflowError)": ("plate: {azimuth_deg: " + "9" * 400 + "}\n",
                                                      "too large for a number; allowed: [-60, 60] deg"),
    "a date that does not exist (ValueError)": ("seed: 2001-02-30\n", "cannot read '2001-02-30' as a date"),
    "a bad time zone (ValueError)": ("seed: 2001-12-14 21:59:43 -99:00\n", "as a date (!!timestamp)"),
    "!!int abc (ValueError)": ("seed: !!int abc\n", "cannot read 'abc' as an integer (!!int)"),
    "!!int '' (IndexError)": ("seed: !!int ''\n", "cannot read '' as an integer"),
    "0b_ (ValueError)": ("seed: 0b_\n", "cannot read '0b_' as an integer"),
    "!!float abc (ValueError)": ("plate: {azimuth_deg: !!float abc}\n", "cannot read 'abc' as a number (!!float)"),
    "!!bool maybe (KeyError)": ("scan: {elevation: !!bool maybe}\n", "cannot read 'maybe' as true or false"),
    "!!timestamp foo (AttributeError)": ("seed: !!timestamp foo\n", "cannot read 'foo' as a date"),
    "a key with a newline (a two-line message)": ('"plate\\nx": 1\n', "plate\\nx = 1: unknown key"),
    "a value with a line separator": ('name: "a\\u2028b"\n', "must be one line of text"),
    "a NUL in the name (ValueError at mkdir)": ('name: "a\\0b"\n', "must be one line of text"),
    "a / in the name (writes outside runs/)": ("name: ../../x\n", "must be usable as a file name"),
    "an empty name": ("name: ''\n", "must be usable as a file name"),
    "extends with a NUL (ValueError from resolve)": ('extends: "a\\0b"\n', "not a usable path (it holds a NUL"),
    "extends a 5000-character name (OSError)": ("extends: " + "x" * 5000 + "\n", "cannot be read: File name too"),
    "extends a folder": ("extends: .\n", "is a folder, not a scenario file"),
    "extends a device": ("extends: /dev/zero\n", "not a regular file"),
    "extends ''": ("extends: ''\n", "extends = '': must be the path of another scenario file"),
    "a sweep of 10^8 trials (hangs in itertools.product)": (
        "sweep: {grid: {" + ", ".join(f"{k}: [{', '.join(map(str, range(100)))}]" for k in
                                      ("seed", "plate.azimuth_deg", "wipe.round_trips", "spray.reciprocations"))
        + "}}\n", "sweep = '100000000 trials': a sweep expands to at most 10000 trials"),
    "a list of 101 rows times a grid of 100": (
        "sweep: {grid: {seed: [" + ", ".join(map(str, range(100))) + "]}, list: ["
        + ", ".join(f"{{plate.azimuth_deg: {i % 60}}}" for i in range(101)) + "]}\n", "sweep = '10100 trials'"),
    "a YAML list": ("- 1\n- 2\n", "a scenario must be a YAML mapping"),
    "a python tag": ("seed: !!python/object/apply:os.system [echo]\n", "not valid YAML"),
}


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize("case", list(FILES), ids=list(FILES))
def test_each_root_cause_is_one_line(tmp_path, capsys, case, command):
    content, fragment = FILES[case]
    line = check_cli(capsys, command, write(tmp_path, content))
    assert line is not None and fragment in line, line
    assert str(tmp_path / "scenario.yaml") in line


SETS = {  # root cause: (--set text, what its one line must say)
    "deep nesting (RecursionError)": ("plate.azimuth_deg=" + DEEP, "nested deeper than 32 levels"),
    "billion laughs": ("description=" + LAUGHS.split(": ", 1)[1], "more than 100000 nodes"),
    "a NUL": ("name=a\x00b", "not a YAML value (line 1, column 2): character #x0000 is not allowed"),
    "a newline in the key": ("plate.az\nimuth_deg=1", "--set: plate.az\\nimuth_deg = '1': unknown key"),
    "a bad date": ("seed=2001-02-30", "cannot read '2001-02-30' as a date"),
    "a huge integer": ("seed=" + "9" * 5000, "refused (line 1, column 1): an integer written with 5000"),
    "no =": ("\u2029" * 3, "expected KEY=VALUE"),
}


@pytest.mark.parametrize("case", list(SETS), ids=list(SETS))
def test_each_set_root_cause_is_one_line(capsys, case):
    text, fragment = SETS[case]
    line = check_cli(capsys, "run", MIRROR, [text])
    assert line is not None and line.startswith("wiper-sim: --set: ") and fragment in line, line


def test_a_scenario_path_that_is_a_folder_or_a_pipe(tmp_path, capsys):
    assert "is a folder, not a scenario file" in check_cli(capsys, "run", tmp_path)
    os.mkfifo(tmp_path / "pipe.yaml")
    assert "not a regular file" in check_cli(capsys, "render", tmp_path / "pipe.yaml")
    assert "no such scenario file" in check_cli(capsys, "sweep", tmp_path / "nope" / "x.yaml")


def test_an_unreadable_file(tmp_path, capsys, monkeypatch):
    path = write(tmp_path, "seed: 1\n")

    def denied(self, *args, **kwargs):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "open", denied)  # root may read a chmod-000 file: refuse the open itself
    assert "cannot be read: Permission denied" in check_cli(capsys, "run", path)


def test_a_file_over_1_mib(tmp_path, capsys):
    path = write(tmp_path, "# " + "x" * config.MAX_FILE_BYTES + "\nseed: 1\n")
    assert "a scenario file is at most 1 MiB of YAML" in check_cli(capsys, "sweep", path)


def test_an_extends_chain_past_the_limit(tmp_path, capsys):
    for i in range(40):
        write(tmp_path, f"extends: s{i + 1}.yaml\n" if i < 39 else "seed: 1\n", f"s{i}.yaml")
    assert "at most 32 scenario files in one extends chain" in check_cli(capsys, "run", tmp_path / "s0.yaml")
    assert load_scenario(tmp_path / "s20.yaml").seed == 1  # 20 files deep is fine


def test_good_scenarios_still_load_and_numbers_stay_typed(tmp_path):
    s = load_scenario(write(tmp_path, "\ufeffseed: 0x10\nplate: {azimuth_deg: 1_0.5}\nname: caf\u00e9 \u00b0\n"))
    assert (s.seed, s.plate.azimuth_deg, s.name) == (16, 10.5, "caf\u00e9 \u00b0")
    aliased = load_scenario(write(tmp_path, "name: &n paper\ndescription: *n\nplate: {material: glass}\n"))
    assert (aliased.description, aliased.plate.material) == ("paper", "glass")


def test_urandom_bytes_through_the_real_command_line(tmp_path):
    """The original report: `head -c 3000 /dev/urandom > bin.yaml; wiper-sim run bin.yaml` ended in a
    UnicodeDecodeError traceback and exit 1."""
    path = tmp_path / "bin.yaml"
    with open("/dev/urandom", "rb") as f:
        path.write_bytes(f.read(3000))
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    result = subprocess.run([sys.executable, "-m", "wiper_sim.cli", "run", str(path), "--out", str(tmp_path / "out")],
                            capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    lines = result.stderr.splitlines()
    assert result.returncode == 2, result.stderr
    assert len(lines) == 1 and lines[0].startswith(f"wiper-sim: {path}: "), result.stderr
    assert "Traceback" not in result.stderr and result.stdout == ""
    assert not (tmp_path / "out").exists() and not (tmp_path / "runs").exists()
