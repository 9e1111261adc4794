"""The console scripts' exit (lsindy_torch.cli.console_script): a single run ends without
the interpreter's teardown, with its exit status, its output flushed and its log written;
anything else (a sweep) exits as usual, its exit handlers run."""
from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent("""
    import atexit, logging, sys
    from lsindy_torch.cli import console_script, ran_single_job

    logging.basicConfig(filename=sys.argv[1], level=logging.INFO)
    atexit.register(lambda: print("teardown ran", flush=True))

    def main():
        if sys.argv[2] == "single":
            ran_single_job()
        sys.stdout.write("no newline, not flushed")
        logging.getLogger("job").info("logged")
        if sys.argv[3] != "none":
            sys.exit(int(sys.argv[3]) if sys.argv[3].isdigit() else sys.argv[3])

    console_script(main)()
""")


def _run(tmp_path, mode: str, code: str):
    log = tmp_path / "job.log"
    out = subprocess.run([sys.executable, "-c", SCRIPT, str(log), mode, code],
                         capture_output=True, text=True, timeout=120)
    return out, log.read_text()


@pytest.mark.parametrize("code, status", [("none", 0), ("0", 0), ("2", 2)])
def test_single_run_ends_without_teardown_keeping_status_output_and_log(tmp_path, code,
                                                                       status):
    out, log = _run(tmp_path, "single", code)
    assert out.returncode == status
    assert out.stdout == "no newline, not flushed"  # flushed; the exit handler did not run
    assert "logged" in log


def test_a_message_exit_is_status_one_with_the_message(tmp_path):
    out, _ = _run(tmp_path, "single", "bad-thing")
    assert out.returncode == 1
    assert "bad-thing" in out.stderr


@pytest.mark.parametrize("code, status", [("none", 0), ("2", 2)])
def test_a_sweep_exits_as_usual(tmp_path, code, status):
    out, log = _run(tmp_path, "sweep", code)
    assert out.returncode == status
    assert out.stdout == "no newline, not flushedteardown ran\n"
    assert "logged" in log
