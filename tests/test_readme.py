"""The README's claims that code can check: its API example runs; its quick start is two commands."""
import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
README = (REPO / "README.md").read_text()


def test_api_example_runs():
    found = re.search(r"## Use the controller.*?```python\n(.*?)```", README, re.S)
    assert found, "the README has no API example"
    block = found.group(1)
    r = subprocess.run([sys.executable, "-c", block], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert r.returncode == 0, r.stderr
    thrust = float(r.stdout.split()[0])
    assert 5.0 < thrust < 9.0  # the default 0.65 kg vehicle 10 cm low: a little more than m g


def test_quick_start_gives_exactly_two_commands():
    found = re.search(r"## Quick start\n\n```sh\n(.*?)```", README, re.S)
    assert found, "the README has no quick start"
    block = found.group(1)
    commands = [line.split("#")[0].strip() for line in block.splitlines() if line.strip()]
    assert commands == ["make demo", "make test"]
    ci = (REPO / ".ci" / "run").read_text()
    assert "make test" in ci
