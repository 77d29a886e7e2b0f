"""`KEY=VALUE` arguments of the command line: JSON or Python literals, and an algorithm argument
the algorithm rejects named in a one-line error (issue 31, item 9)."""

import pytest

from lunar_gym.cli import main as cli
from lunar_gym.validation import parse_value


@pytest.mark.parametrize(
    "text, value",
    [("True", True), ("false", False), ("None", None), ("null", None), ("3", 3), ("1e-3", 1e-3),
     ("[1, 2]", [1, 2]), ("(1, 2)", (1, 2)), ("'a b'", "a b"), ("fast", "fast"),
     ("__import__('os')", "__import__('os')"), ("1 +", "1 +"), ("", "")],
)  # fmt: skip
def test_values_are_json_then_python_literals_then_text(text, value):
    assert parse_value(text) == value and type(parse_value(text)) is type(value)


def test_an_env_argument_may_be_a_python_literal(capsys):
    argv = ["simulate", "--env", "L2Halo-v0", "--controller", "zero", "--revs", "0.25"]
    assert cli([*argv, "--env-arg", "estimate_bias=True"]) == 0
    capsys.readouterr()
    assert cli([*argv, "--env-arg", "navigation=False"]) == 0
    assert cli([*argv, "--env-arg", "navigation=maybe"]) == 2
    assert "navigation must be True or False, got 'maybe'" in capsys.readouterr().err


def test_an_algorithm_argument_the_algorithm_rejects_is_one_line_naming_it(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    argv = ["train", "--algo", "ppo", "--env", "L2Halo-v0", "--steps", "64", "--revs", "0.25",
            "--out", str(tmp_path / "run"), "--algo-arg", "learning_rate=fast"]  # fmt: skip
    assert cli(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "learning_rate" in err and "'fast'" in err
