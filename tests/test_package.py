"""Packaging promises: a light import, the console script, shipped data."""

import json
import subprocess
import sys

import pytest

import fourws


def test_import_loads_no_torch_sb3_or_pyplot_and_registers_envs():
    code = ("import sys, time; t = time.perf_counter(); import fourws; dt = time.perf_counter() - t; "
            "import gymnasium as gym; "
            "print(dt, [m for m in ('torch', 'stable_baselines3', 'matplotlib.pyplot') if m in sys.modules], "
            "'fourws/CropRowNav-v0' in gym.registry)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out[1:] == ["[]", "True"]


HEAVY = ("torch", "stable_baselines3", "ray", "onnx", "onnxruntime", "onnxscript", "matplotlib.pyplot")


def _modules_loaded_by(argv: list[str]) -> list[str]:
    """The modules ``fourws ARGV`` has imported when it exits (run in a fresh interpreter)."""
    code = ("import json, sys\n"
            "from fourws.apps.cli import main\n"
            "try:\n"
            f"    main({argv!r})\n"
            "except SystemExit:\n"
            "    pass\n"
            "sys.stderr.write(json.dumps(sorted(sys.modules)))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "usage: fourws" in out.stdout
    return json.loads(out.stderr)


@pytest.mark.parametrize("argv", [["--help"], ["eval", "--help"]])
def test_help_imports_no_heavy_library_and_no_rl_module(argv):
    # The top-level parser lists the subcommands without importing their modules; a
    # subcommand's options need no fourws.rl module (the library loads only in run).
    loaded = _modules_loaded_by(argv)
    assert [m for m in HEAVY if m in loaded] == []
    assert [m for m in loaded if m == "fourws.rl" or m.startswith("fourws.rl.")] == []
    commands = [m for m in loaded if m.startswith("fourws.apps.commands.") and m != "fourws.apps.commands.common"]
    assert commands == ([] if argv == ["--help"] else ["fourws.apps.commands.eval"])


def test_every_command_parser_and_the_deployment_runtime_load_nothing_heavy():
    # Every subcommand's options are built with light imports; the heavy libraries load
    # only when a command runs, and the ONNX runtime module loads onnxruntime lazily.
    code = ("import sys; from fourws.apps.cli import COMMANDS, build_parser; import fourws.rl.onnx_policy\n"
            "for name in COMMANDS: build_parser(name)\n"
            f"print([m for m in {HEAVY!r} if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_rl_constants_are_the_library_s():
    # The command line reads these names from fourws.rl.constants, the library re-exports them.
    from fourws.rl import constants, export, sweep, training

    assert training.ALGOS is constants.ALGOS and sweep.BANDS is constants.BANDS
    assert export.DEFAULT_OPSET == constants.DEFAULT_OPSET and export.VECNORMALIZE_FILES is constants.VECNORMALIZE_FILES
    assert set(training.HYPERPARAMS) == set(constants.ALGOS) == set(training.DEFAULT_N_ENVS)


def test_console_script_version():
    out = subprocess.run([sys.executable, "-m", "fourws", "--version"], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == f"fourws {fourws.__version__}"


def test_shipped_policies_are_package_data():
    from fourws.rl.evaluation import shipped_policy_path

    for name in ("ppo_croprownav", "ppo_rowtracking"):
        path = shipped_policy_path(name)
        assert path.is_file() and path.with_suffix(".json").is_file(), name


def test_no_env_id_string_dispatch_in_the_package():
    # What fourws knows about an environment id comes from its spec (fourws.envs.spec),
    # never from comparing ids: no `env_id == "fourws/..."` (or `in (...)`) anywhere.
    import ast
    from pathlib import Path

    root = Path(fourws.__file__).parent
    found = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(node, ast.Compare):
                continue
            operands = [node.left, *node.comparators]
            literals = [c for o in operands for c in ast.walk(o) if isinstance(c, ast.Constant)]
            if any(isinstance(c.value, str) and c.value.startswith("fourws/") for c in literals):
                found.append(f"{path.relative_to(root.parent)}:{node.lineno}")
    assert found == [], f"environment ids compared as strings (use fourws.envs.spec.get_spec): {found}"


def test_subcommand_help_shows_the_defaults(capsys):
    import pytest

    from fourws.apps.cli import main

    with pytest.raises(SystemExit):
        main(["eval", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--episodes EPISODES episodes (the paper evaluates 420) (default: 420)" in text
    assert "(default: the run's, else geometric)" in text
    assert "(default: out/eval)" in text


@pytest.mark.slow
def test_wheel_ships_the_benchmark_suites_and_fourws_bench_finds_them(tmp_path):
    # `fourws bench` runs from an installed wheel: the suites are package modules
    # (fourws/apps/benchmarks/), found without a checkout or FOURWS_BENCHMARKS.
    import os
    import shutil
    import zipfile
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    suites = sorted(p.name for p in (repo / "fourws" / "apps" / "benchmarks").glob("bench_*.py"))
    assert "bench_kinematics.py" in suites and not list((repo / "benchmarks").glob("bench_*.py"))
    src = tmp_path / "src"  # a copy, so that concurrent runs never share build/ or *.egg-info
    src.mkdir()
    for name in ("setup.cfg", "pyproject.toml", "LICENSE", "README.md"):
        shutil.copy2(repo / name, src / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "*.zip")  # no policies: faster
    for package in ("fourws", "fields"):
        shutil.copytree(repo / package, src / package, ignore=ignore)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input"]
    dist = tmp_path / "dist"
    subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-w", str(dist), str(src)],
                   check=True, capture_output=True, timeout=120)
    (wheel,) = dist.glob("fourws-*.whl")
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
    assert {f"fourws/apps/benchmarks/{name}" for name in suites} <= names
    assert {"fourws/apps/benchmarks/__init__.py", "fourws/apps/commands/__init__.py",
            "fourws/apps/commands/bench.py"} <= names

    site = tmp_path / "site"
    subprocess.run([*pip, "install", "--no-deps", "--no-index", "--target", str(site), str(wheel)],
                   check=True, capture_output=True, timeout=120)
    env = {k: v for k, v in os.environ.items() if k != "FOURWS_BENCHMARKS"} | {"PYTHONPATH": str(site)}
    code = ("import sys, fourws; from fourws.apps.benchmark import suite_names\n"
            "assert fourws.__file__.startswith(sys.argv[1]), fourws.__file__\n"
            "print(' '.join(suite_names()))")
    out = subprocess.run([sys.executable, "-c", code, str(site)], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == [name.removeprefix("bench_").removesuffix(".py") for name in suites]
    # The command line lists them too (an unknown suite is refused with the list, nothing runs).
    cli = subprocess.run([sys.executable, "-m", "fourws", "bench", "no-such-suite", "--json", str(tmp_path / "b.json")],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert cli.returncode == 2 and "kinematics" in cli.stderr and "versions" in cli.stderr, cli.stderr
