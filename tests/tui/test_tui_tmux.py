"""The real app in a real terminal: run it under tmux and read the screen with `capture-pane`."""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest
from helpers import write_session

pytestmark = pytest.mark.skipif(shutil.which("tmux") is None, reason="tmux is not installed")

VIEW = ("import typer; from pourcli.cli import view; "
        "app = typer.Typer(); view.register(app); app.command()(print); app()")
LIVE = ("from pourcli.tui import run_with_dashboard; from pourcli.workflow import PourJob, PourRequest; "
        "o = run_with_dashboard(PourJob(PourRequest(100), seed=1, session='live')); "
        "print('RESULT', o.summary['status'], o.summary['status_reason'])")


class Tmux:
    """One detached tmux session running `command` on a server of its own (`-L`), so parallel
    tests and other users' tmux never share its state; the pane stays open after the command exits."""

    def __init__(self, command: str, home: Path, size: tuple[int, int] = (120, 40)) -> None:
        self.name = f"pour-test-{uuid.uuid4().hex[:8]}"
        # -u: a COLUMNS/LINES inherited from the test runner would override the pane size
        env = f"-u COLUMNS -u LINES POUR_HOME={shlex.quote(str(home))} TERM=xterm-256color"
        shell = f"cd {shlex.quote(os.getcwd())} && env {env} {command}; echo EXIT=$?; sleep 30"
        self._tmux("new-session", "-d", "-s", self.name, "-x", str(size[0]), "-y", str(size[1]), shell, check=True)

    def _tmux(self, *args: str, check: bool = False) -> str:
        done = subprocess.run(["tmux", "-L", self.name, *args], capture_output=True, text=True, check=check)
        return done.stdout

    def screen(self) -> str:
        return self._tmux("capture-pane", "-p", "-t", self.name)

    def wait_for(self, *texts: str, timeout_s: float = 20.0) -> str:
        """The screen once every one of `texts` is on it (a panel may be drawn a frame after another)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            screen = self.screen()
            if all(text in screen for text in texts):
                return screen
            time.sleep(0.1)
        raise AssertionError(f"{texts!r} never all appeared; the screen was:\n{self.screen()}")

    def press(self, key: str) -> None:
        self._tmux("send-keys", "-t", self.name, key, check=True)

    def close(self) -> None:
        self._tmux("kill-server")


def test_pour_view_in_a_real_terminal(workspace) -> None:
    write_session("demo", n=2)
    tmux = Tmux(f"{shlex.quote(sys.executable)} -c {shlex.quote(VIEW)} view demo --speed 8", workspace)
    try:
        screen = tmux.wait_for("replay: end", "result    ok", "+1.0 mL")
        assert "angle θ (deg)" in screen and "poured (mL)" in screen and "trial 1 of 2" in screen
        assert any("\u2800" < ch <= "\u28ff" for ch in screen)  # the braille plot lines are drawn
        tmux.press("n")
        tmux.wait_for("trial 2 of 2")
        tmux.press("q")
        assert "EXIT=0" in tmux.wait_for("EXIT=")
    finally:
        tmux.close()


@pytest.mark.slow
def test_live_pour_aborts_with_space_and_keeps_the_result(workspace) -> None:
    tmux = Tmux(f"{shlex.quote(sys.executable)} -c {shlex.quote(LIVE)}", workspace, size=(160, 50))
    try:
        tmux.wait_for("phase     pour", timeout_s=30)
        tmux.press("q")  # refused while pouring
        tmux.wait_for("a pour is running")
        tmux.press("Space")
        tmux.wait_for("state     done", "aborted by the operator", "result    aborted", timeout_s=30)
        tmux.press("q")
        screen = tmux.wait_for("EXIT=")
        assert "RESULT aborted aborted by the operator" in screen and "EXIT=0" in screen
        assert len(list((workspace / "sessions" / "live").glob("0001-eval.h5"))) == 1
    finally:
        tmux.close()
