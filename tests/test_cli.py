import pytest

from langservo.cli import build_parser, main


def test_help_lists_commands(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    assert "langservo" in capsys.readouterr().out


def test_no_command_prints_help_and_fails(capsys):
    assert main([]) == 2
    assert "usage" in capsys.readouterr().out


def test_parser_builds():
    assert build_parser().prog == "langservo"


def test_registering_the_commands_imports_no_heavy_library():
    # Every `langservo` call builds the whole parser: torch, transformers, PyBullet, OpenCV and
    # matplotlib load when a command runs, not for `--help`.
    import subprocess
    import sys

    code = ("import sys; from langservo.cli import build_parser; build_parser(); "
            "heavy = [m for m in ('torch', 'transformers', 'pybullet', 'cv2', 'matplotlib') if m in sys.modules]; "
            "assert not heavy, heavy")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
