"""The README's two set-up commands exist, and CI runs the test command word for word."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _commands():
    text = (ROOT / "README.md").read_text()
    return re.findall(r"```bash\n(.+?)\n```", text)


def test01_exactly_two_setup_commands():
    cmds = _commands()
    assert len(cmds) == 2
    assert all("\n" not in c for c in cmds)
    assert cmds[0].endswith("fxgen study demo")
    assert "pytest" in cmds[1]


def test02_ci_runs_the_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text()
    assert _commands()[1] in ci.splitlines()


def test03_the_main_command_s_study_is_small():
    """The demo study the main command runs: a few pairs on the default head, by preset name."""
    from fxgen.spec.study import expand, load_study

    study, _ = load_study("demo")
    cells = expand(study)
    assert study.name == "demo" and 2 <= len(cells) <= 8
    assert all(not face.get("model") and not face.get("mesh") for face in study.factors.faces)
