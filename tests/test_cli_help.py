"""Every sub-command of the ``fedetr`` CLI has a working ``--help`` that stays light."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

from fedetr.cli import COMMANDS, main


def run_help(argv, capsys) -> str:
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("command", COMMANDS)
def test_command_help(command, capsys):
    out = run_help([command, "--help"], capsys)
    assert out.startswith(f"usage: fedetr {command}")
    assert "-h, --help" in out


def test_top_level_help_lists_every_command(capsys):
    out = run_help(["--help"], capsys)
    for command in COMMANDS:
        assert re.search(rf"^\s+{command}\b", out, re.MULTILINE), f"{command} missing from `fedetr --help`"


def test_help_does_not_import_torch():
    code = ("import sys\nfrom fedetr.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in ('torch', 'cv2', 'matplotlib') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip().splitlines()[-1] == "[]", "a sub-command imports heavy modules at import time"
