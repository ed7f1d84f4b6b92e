"""Writes the malformed-input corpus (tests/corpus/{gains,scenario,tune,sweep}) from
the shipped files, one edit per file; each file's header says what is wrong
(`# key:` must appear in the error, `# file:` names the file blamed if not
the corpus file itself). Run it after a change of the file formats:
`.venv/bin/python tests/corpus/make_corpus.py`."""
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
C = ROOT / "tests" / "corpus"
GAINS = (ROOT / "scenarios" / "gains_paper.toml").read_text()
GAINS = "\n".join(ln for ln in GAINS.splitlines() if not ln.startswith("#:schema")) + "\n"
SCEN = (ROOT / "scenarios" / "paper_line.toml").read_text()
SCEN = "\n".join(ln for ln in SCEN.splitlines() if not ln.startswith("#"))
SCEN = SCEN.replace('file = "gains_paper.toml"', 'file = "../../../scenarios/gains_paper.toml"') + "\n"
TUNE = '''name = "t"
gains = "../../../scenarios/gains_paper.toml"
wheel_limit = 30.0
trials = 2

[sweeps]
nominal = "../../../scenarios/sweep_nominal.toml"

[parameters]
gamma = [0.2, 5.0]

[[objectives]]
sweep = "nominal"
metric = "rms_over_run.max"
direction = "minimize"
'''
SWEEP = '''name = "s"
description = "corpus"
scenarios = ["../../../scenarios/paper_line.toml"]
runs = 2
seed = 1
laws = ["composite"]
omega_sources = ["gyro"]

[initial]
dX = [-0.1, 0.1]
heading_guess_error = [-0.1, 0.1]

[slip]
by = "time"
switches = [0, 2]
at = [10.0, 90.0]
i = [0.0, 0.6]

[noise]
xy_std = [0.0, 0.002]
gyro_bias = [-0.005, 0.005]

[run]
wheel_limit = 30.0

[report]
worst = 2
'''


def sub(text, pattern, repl):
    new, n = re.subn(pattern, repl, text, count=1, flags=re.M | (re.S if "(?=" in pattern else 0))
    assert n == 1, pattern
    return new


def write(kind, name, key, text, what, file=None):
    head = f"# {what}\n# key: {key}\n" + (f"# file: {file}\n" if file else "")
    data = head.encode() + (text if isinstance(text, bytes) else text.encode())
    (C / kind / f"{name}.toml").write_bytes(data)


g = lambda pat, rep: sub(GAINS, pat, rep)  # noqa: E731
gains = [
    ("huge_integer", "[control].k1", g(r"^k1 = .*$", "k1 = 1" + "0" * 400), "an integer beyond the float range"),
    ("integer_digits", "malformed TOML", g(r"^k1 = .*$", "k1 = 1" + "0" * 5000), "an integer beyond Python's digit limit"),
    ("not_utf8", "UTF-8", GAINS.encode().replace(b"# m, wheel separation", b"# m, \xff\xfe"), "non-UTF-8 bytes"),
    ("nested_deep", "nested too deeply", g(r"^k1 = .*$", "k1 = " + "[" * 3000 + "1" + "]" * 3000), "an array nested 3000 deep"),
    ("nested_shallow", "[control].k1", g(r"^k1 = .*$", "k1 = " + "[" * 200 + "1" + "]" * 200), "an array nested 200 deep where a number belongs"),
    ("list_for_string", "[adaptation].law", g(r'^law = .*$', 'law = ["derived"]'), "a list where a string belongs"),
    ("table_for_number", "[control].k2", g(r"^k2 = .*$", "k2 = { value = 6.0 }"), "a table where a number belongs"),
    ("string_for_number", "[control].k3", g(r"^k3 = .*$", 'k3 = "three"'), "a string where a number belongs"),
    ("bool_for_number", "[adaptation].rho_L", g(r"^rho_L = .*$", "rho_L = true"), "a boolean where a number belongs"),
    ("date_for_number", "[sampling].Ts", g(r"^Ts = .*$", "Ts = 1979-05-27"), "a date where a number belongs"),
    ("nan_length", "[robot].b", g(r"^b = .*$", "b = nan"), "nan"),
    ("inf_length", "[robot].r", g(r"^r = .*$", "r = inf"), "inf"),
    ("subnormal_length", "[robot].b", g(r"^b = .*$", "b = 1e-310"), "a subnormal length"),
    ("negative_length", "[robot].r", g(r"^r = .*$", "r = -0.125"), "a negative radius"),
    ("epsilon_large", "[observer].epsilon", g(r"^epsilon = .*$", "epsilon = 2.0"), "epsilon above |zhat| ~ 1: every step fails"),
    ("epsilon_underflow", "[observer].epsilon", g(r"^epsilon = .*$", "epsilon = 1e-30"), "epsilon^2 below the smallest normal float"),
    ("huge_gain", "[control].k1", g(r"^k1 = .*$", "k1 = 1e9"), "a gain beyond the physical bound"),
    ("a_order", "[adaptation]", g(r"^a_max = .*$", "a_max = 0.5"), "a_min above a_max"),
    ("v_order", "[observer]", g(r"^v_min = .*$", "v_min = 10.0"), "v_min above v_max"),
    ("slip_bound", "[adaptation].a_max", g(r"^a_max = .*$", "a_max = 1e6"), "a_max beyond the physical slip bound"),
    ("unknown_key", "[control]", g(r"^k3 = .*$", "k3 = 3.0\nk4 = 1.0"), "an unknown key"),
    ("unknown_section", "[extra]", GAINS + "\n[extra]\nx = 1\n", "an unknown section"),
    ("missing_key", "'k3'", g(r"^k3 = .*\n", ""), "a missing key"),
    ("missing_section", "[envelope]", GAINS[: GAINS.index("[envelope]")], "a missing section"),
    ("empty", "[robot]", "", "an empty file"),
    ("array_of_tables", "robot", GAINS.replace("[robot]", "[[robot]]"), "an array of tables where a table belongs"),
    ("ts_negative", "[sampling].Ts", g(r"^Ts = .*$", "Ts = -0.001"), "a negative sample period"),
    ("ts_huge", "[sampling].Ts", g(r"^Ts = .*$", "Ts = 100.0"), "a sample period beyond the bound of the model"),
    ("wheel_negative", "[sampling].wheel_limit", g(r"^wheel_limit = .*$", "wheel_limit = -30.0"), "a negative wheel limit"),
    ("envelope_reversed", "[envelope]", g(r"^position = .*$", "position = [100.0, -100.0]"), "an empty position range"),
    ("envelope_type", "[envelope].position", g(r"^position = .*$", 'position = "everywhere"'), "a string for a range"),
    ("envelope_speed", "reference_speed", g(r"^reference_speed = .*$", "reference_speed = [0.1, 50.0]"), "a reference speed above v_max"),
    ("envelope_three", "[envelope].reference_speed", g(r"^reference_speed = .*$", "reference_speed = [0.1, 1.0, 2.0]"), "three numbers for a range"),
    ("malformed", "malformed TOML", "[robot\nb = 1\n", "malformed TOML"),
    ("omega_source", "[observer].omega_source", g(r"^omega_source = .*$", 'omega_source = "compass"'), "an unknown choice"),
]
for name, key, text, what in gains:
    write("gains", name, key, text, what)

s = lambda pat, rep, base=SCEN: sub(base, pat, rep)  # noqa: E731
RANDOM = s(r'^\[slip\].*?(?=^\[gains\])', '[slip]\nkind = "random"\nseed = 1\nmean_interval = 1e-9\nlow = 1.0\nhigh = 2.0\n\n')
scenario = [
    ("samples_duration", "[run]", s(r"^duration = .*$", "duration = 1e6"), "a duration of 1e9 samples"),
    ("samples_ts", "[run]", s(r"^Ts = .*$", "Ts = 1e-9"), "a tiny Ts: 1e11 samples"),
    ("random_dense", "[slip].mean_interval", RANDOM, "a random schedule switching every ns"),
    ("random_seed_float", "[slip].seed", sub(RANDOM, r"^seed = .*$", "seed = 1.5"), "a float seed"),
    ("override_run_key", "[gains]", s(r'^file = (.*)$', r'file = \1\n[gains.overrides]\nTs = 0.002'), "a run setting in [gains.overrides]"),
    ("override_unknown", "[gains.overrides]", s(r'^file = (.*)$', r'file = \1\n[gains.overrides]\nzeta = 1.0'), "an unknown gain in overrides"),
    ("override_type", "[gains.overrides]", s(r'^file = (.*)$', r'file = \1\n[gains.overrides]\nk1 = "big"'), "a string gain in overrides"),
    ("estimate_outside", "[initial].a_hat_L", s(r"^a_hat_L = .*$", "a_hat_L = 0.5"), "an initial estimate below a_min"),
    ("slip_kind", "[slip]", s(r'^kind = "time"', 'kind = "ice"'), "an unknown slip kind"),
    ("schedule_order", "[slip]", s(r"^a_L = .*$", "a_L = [[0.0, 1.0], [30.0, 1.5], [20.0, 1.0]]"), "schedule times not increasing"),
    ("schedule_value", "[slip]", s(r"^a_L = .*$", "a_L = [[0.0, 0.5]]"), "a slip parameter below 1"),
    ("schedule_nested", "[slip].a_L[0][0]", s(r"^a_L = .*$", "a_L = [[[0.0, 1.0]]]"), "a schedule nested one level too deep"),
    ("schedule_string", "[slip].a_L", s(r"^a_L = .*$", 'a_L = "1.0"'), "a string for a schedule"),
    ("gains_missing", "no such file", s(r'^file = .*$', 'file = "no_such_gains.toml"'), "a gains file that does not exist", "no_such_gains.toml"),
    ("gains_directory", "not a regular file", s(r'^file = .*$', 'file = "."'), "a directory as the gains file", "corpus/scenario"),
    ("gains_sign_error", "[control] k1", s(r'^file = .*$', 'file = "../support/negative_k1.toml"'), "a gains file with a sign error", "negative_k1.toml"),
    ("huge_integer", "[reference].v_r", s(r"^v_r = .*$", "v_r = 1" + "0" * 400), "an integer beyond the float range"),
    ("not_utf8", "UTF-8", SCEN.encode().replace(b'name = "paper_line"', b'name = "paper_\xc3\x28line"'), "non-UTF-8 bytes"),
    ("heading_guess", "[initial].heading_guess", s(r"^heading_guess = .*$", 'heading_guess = "north"'), "an unknown heading guess"),
    ("name_list", "name", s(r"^name = .*$", 'name = ["a", "b"]'), "a list where a string belongs"),
    ("duration_short", "[run]", s(r"^duration = .*$", "duration = 0.0001"), "a run shorter than one sample"),
    ("ts_above_bound", "Ts", s(r"^Ts = .*$", "Ts = 0.01"), "Ts above the observer's contraction bound"),
    ("noise_negative", "[noise].xy_std", SCEN + "\n[noise]\nxy_std = -1.0\n", "a negative noise std"),
    ("inf_position", "[reference].x0", s(r"^x0 = .*$", "x0 = -inf"), "an infinite position"),
    ("nested_deep", "nested too deeply", s(r"^x0 = .*$", "x0 = " + "[" * 3000 + "]" * 3000), "an array nested 3000 deep"),
    ("unknown_section", "[extra]", SCEN + "\n[extra]\nx = 1\n", "an unknown section"),
    ("missing_section", "[slip]", re.sub(r"^\[slip\].*?(?=^\[gains\])", "", SCEN, flags=re.M | re.S), "a missing section"),
    ("outside_position", "[initial].X", s(r"^X = .*$", "X = -500.0"), "a start outside the gains' envelope"),
    ("outside_speed", "[reference].v_r", s(r"^v_r = .*$", "v_r = 5.0"), "a reference speed outside the gains' envelope"),
    ("outside_yaw_rate", "[reference].omega_r", s(r"^omega_r = .*$", "omega_r = 50.0"), "a reference yaw rate beyond omega_max"),
    ("position_patch", "[slip]", s(r'^\[slip\].*?(?=^\[gains\])', '[slip]\nkind = "position"\nspacing = 1.0\nlength = 2.0\noffset = 0.0\na_L = 1.2\na_R = 1.2\n\n'), "a patch longer than its spacing"),
]
for row in scenario:
    write("scenario", *row[:4], *row[4:])

t = lambda pat, rep: sub(TUNE, pat, rep)  # noqa: E731
tune = [
    ("param_ts", "[parameters]", t(r"^gamma = .*$", "Ts = [0.0005, 0.002]"), "Ts is a run setting"),
    ("param_wheel_limit", "[parameters]", t(r"^gamma = .*$", "wheel_limit = [10.0, 30.0]"), "wheel_limit is a run setting"),
    ("param_geometry", "[parameters]", t(r"^gamma = .*$", "b = [0.4, 0.6]"), "the geometry is not a gain"),
    ("param_unknown", "[parameters]", t(r"^gamma = .*$", "zeta = [1.0, 2.0]"), "an unknown gain"),
    ("param_reversed", "[parameters]", t(r"^gamma = .*$", "gamma = [5.0, 0.2]"), "a reversed range"),
    ("param_inf", "[parameters].gamma", t(r"^gamma = .*$", "gamma = [0.2, inf]"), "an infinite bound"),
    ("param_three", "[parameters].gamma", t(r"^gamma = .*$", "gamma = [0.2, 1.0, 5.0]"), "three numbers for a range"),
    ("param_huge_integer", "[parameters].gamma", t(r"^gamma = .*$", "gamma = [1, 1" + "0" * 400 + "]"), "an integer beyond the float range"),
    ("param_none", "[parameters]", t(r"^gamma = .*\n", ""), "no parameter to tune"),
    ("trials_huge", "trials", t(r"^trials = .*$", "trials = 1000000000"), "a billion trials"),
    ("trials_float", "trials", t(r"^trials = .*$", "trials = 3.0"), "a float for a count"),
    ("runs_zero", "runs", t(r"^trials = .*$", "trials = 2\nruns = 0"), "zero runs per sweep"),
    ("sweeps_empty", "sweeps", t(r"^nominal = .*$", ""), "no sweep"),
    ("sweeps_string", "sweeps", t(r"^\[sweeps\]\nnominal = .*$", 'sweeps = "x.toml"'), "a string where a table belongs"),
    ("sweep_missing", "no such file", t(r"^nominal = .*$", 'nominal = "no_such_sweep.toml"'), "a sweep file that does not exist", "no_such_sweep.toml"),
    ("sweep_bad", "[slip].i", t(r"^nominal = .*$", 'nominal = "../support/bad_sweep.toml"'), "a malformed sweep spec", "bad_sweep.toml"),
    ("objective_metric", "metric", t(r"^metric = .*$", 'metric = "beauty"'), "an unknown objective metric"),
    ("objective_sweep", "objectives[0].sweep", t(r'^sweep = .*$', 'sweep = "robust"'), "an objective on a sweep not in [sweeps]"),
    ("objective_direction", "direction", t(r"^direction = .*$", 'direction = "sideways"'), "an unknown direction"),
    ("sampler", "sampler", t(r"^trials = .*$", 'trials = 2\nsampler = "nsga2"'), "NSGA-II for one objective"),
    ("name_path", "name", t(r"^name = .*$", 'name = "../etc"'), "a study name with a path in it"),
    ("unknown_key", "'foo'", TUNE.replace('name = "t"', 'name = "t"\nfoo = 1'), "an unknown key"),
    ("parameters_array", "parameters", t(r"^\[parameters\]\ngamma = .*$", "parameters = [1, 2]"), "an array where a table belongs"),
    ("missing_objectives", "objectives", TUNE[: TUNE.index("[[objectives]]")], "a missing section"),
    ("not_utf8", "UTF-8", TUNE.encode().replace(b'name = "t"', b'name = "\xff"'), "non-UTF-8 bytes"),
    ("nested_deep", "nested too deeply", t(r"^gamma = .*$", "gamma = " + "[" * 3000 + "]" * 3000), "an array nested 3000 deep"),
]
for row in tune:
    write("tune", *row[:4], *row[4:])

w = lambda pat, rep: sub(SWEEP, pat, rep)  # noqa: E731
sweep = [
    ("name_path", "name", w(r"^name = .*$", 'name = "../../x"'), "a sweep name with a path in it (it names files)"),
    ("name_empty", "name", w(r"^name = .*$", 'name = ""'), "an empty sweep name"),
    ("name_missing", "'name'", w(r"^name = .*\n", ""), "a missing key"),
    ("description_long", "description", w(r"^description = .*$", 'description = "' + "x" * 3000 + '"'), "a description above the length limit"),
    ("runs_zero", "runs", w(r"^runs = .*$", "runs = 0"), "zero runs"),
    ("runs_huge", "runs", w(r"^runs = .*$", "runs = 1000000000"), "a billion runs"),
    ("runs_float", "runs", w(r"^runs = .*$", "runs = 2.0"), "a float for a count"),
    ("huge_integer", "seed", w(r"^seed = .*$", "seed = 1" + "0" * 400), "an integer beyond 2^63"),
    ("integer_digits", "malformed TOML", w(r"^seed = .*$", "seed = 1" + "0" * 5000), "an integer beyond Python's digit limit"),
    ("seed_negative", "seed", w(r"^seed = .*$", "seed = -1"), "a negative seed"),
    ("scenarios_empty", "scenarios", w(r"^scenarios = .*$", "scenarios = []"), "no base scenario"),
    ("scenario_missing", "no such file", w(r"^scenarios = .*$", 'scenarios = ["no_such_scenario.toml"]'), "a base scenario that does not exist", "no_such_scenario.toml"),
    ("scenario_directory", "not a regular file", w(r"^scenarios = .*$", 'scenarios = ["."]'), "a directory as a base scenario", "corpus/sweep"),
    ("scenario_bad", "[initial].X", w(r"^scenarios = .*$", 'scenarios = ["../scenario/outside_position.toml"]'), "a malformed base scenario", "outside_position.toml"),
    ("laws_unknown", "[laws][0]", w(r"^laws = .*$", 'laws = ["magic"]'), "an unknown law"),
    ("laws_empty", "laws", w(r"^laws = .*$", "laws = []"), "no law"),
    ("laws_long", "laws", w(r"^laws = .*$", "laws = [" + ", ".join(['"fixed"'] * 9) + "]"), "more laws than there are"),
    ("omega_unknown", "[omega_sources][0]", w(r"^omega_sources = .*$", 'omega_sources = ["compass"]'), "an unknown omega source"),
    ("dx_reversed", "[initial].dX", w(r"^dX = .*$", "dX = [0.1, -0.1]"), "a reversed range"),
    ("dx_string", "[initial].dX", w(r"^dX = .*$", 'dX = "wide"'), "a string for a range"),
    ("dx_three", "[initial].dX", w(r"^dX = .*$", "dX = [-0.1, 0.0, 0.1]"), "three numbers for a range"),
    ("dx_huge_integer", "[initial].dX", w(r"^dX = .*$", "dX = [0, 1" + "0" * 400 + "]"), "an integer beyond the float range in a range"),
    ("switches_huge_integer", "[slip].switches", w(r"^switches = .*$", "switches = [0, 1" + "0" * 400 + "]"), "an integer beyond 2^64 for a count"),
    ("dx_envelope", "[initial].dX", w(r"^dX = .*$", "dX = [-0.1, 150.0]"), "initial positions outside the gains' envelope"),
    ("heading_huge", "[initial].heading_guess_error", w(r"^heading_guess_error = .*$", "heading_guess_error = [-0.1, 5e3]"), "heading guesses beyond a scenario's angle bound"),
    ("slip_ratio_one", "[slip].i", w(r"^i = .*$", "i = [0.0, 1.0]"), "a slip ratio of 1 (a_k infinite)"),
    ("slip_above_max", "[slip].i", w(r"^i = .*$", "i = [0.0, 0.995]"), "a_k = 200, above SLIP_MAX"),
    ("switches_huge", "[slip].switches", w(r"^switches = .*$", "switches = [0, 1000]"), "too many switches"),
    ("switches_float", "[slip].switches", w(r"^switches = .*$", "switches = 2.5"), "a float for a count"),
    ("slip_by", "[slip].by", w(r'^by = .*$', 'by = "mood"'), "an unknown slip mode"),
    ("noise_negative", "[noise].xy_std", w(r"^xy_std = .*$", "xy_std = [-1.0, 0.0]"), "a negative noise std"),
    ("noise_huge", "[noise].gyro_bias", w(r"^gyro_bias = .*$", "gyro_bias = [-5e3, 0.0]"), "a gyro bias beyond a scenario's bound"),
    ("wheel_huge", "[run].wheel_limit", w(r"^wheel_limit = .*$", "wheel_limit = 5e4"), "a wheel limit beyond a scenario's bound"),
    ("wheel_nan", "[run].wheel_limit", w(r"^wheel_limit = .*$", "wheel_limit = nan"), "nan"),
    ("worst_huge", "[report].worst", w(r"^worst = .*$", "worst = 1000"), "too many worst runs"),
    ("unknown_key", "[report]: unknown key 'worse'", w(r"^worst = .*$", "worst = 2\nworse = 3"), "an unknown key"),
    ("unknown_section", "[extra]", SWEEP + "\n[extra]\nx = 1\n", "an unknown section"),
    ("not_utf8", "UTF-8", SWEEP.encode().replace(b'name = "s"', b'name = "\xff"'), "non-UTF-8 bytes"),
    ("nested_deep", "nested too deeply", w(r"^dX = .*$", "dX = " + "[" * 3000 + "]" * 3000), "an array nested 3000 deep"),
    ("malformed", "malformed TOML", "[slip\nby = 1\n", "malformed TOML"),
]
(C / "sweep").mkdir(exist_ok=True)
for row in sweep:
    write("sweep", *row[:4], *row[4:])

neg = sub(GAINS, r"^k1 = .*$", "k1 = -2.0")
(C / "support" / "bad_sweep.toml").write_text("# A sweep spec with a slip ratio of 1 (a_k infinite), referenced by the tune corpus.\n" + (ROOT / "scenarios" / "sweep_nominal.toml").read_text().replace('by = "scenario"', 'by = "time"\ni = [0.0, 1.0]').replace('"paper_', '"../../../scenarios/paper_'))
(C / "support" / "negative_k1.toml").write_text("# A valid file with a sign error (k1 < 0), referenced by the scenario corpus.\n" + neg)
print(len(gains), len(scenario), len(tune), len(sweep))
