"""``fishtrack run`` as a program ends its process without the interpreter's teardown.

After a run everything is written (write-then-rename) and the teardown only frees memory,
runs the atexit handlers and destroys XLA's clients (1–2 s under load, docs/batch.md round 18),
so ``main()`` called as the program (no ``argv``) ends with ``os._exit`` once the standard
streams are flushed. Checked in subprocesses: the exit status is the run's, what it printed
is all there, and an atexit handler registered before does not run — unless
``FISHTRACK_FAST_EXIT=0``, or ``main`` is given its ``argv`` (a caller in the same process).
"""

import os
import subprocess
import sys
import textwrap

import pytest

CODE = textwrap.dedent("""
    import atexit, sys
    atexit.register(lambda: print("ATEXIT-RAN", flush=True))
    missing, out, explicit = sys.argv[1], sys.argv[2], sys.argv[3] == "1"
    args = ["run", missing, "--out", out, "--quiet", "--no-video"]
    from fishtrack.cli import main
    if explicit:
        rc = main(args)
        print("RETURNED", rc, flush=True)
    else:
        sys.argv = ["fishtrack", *args]
        print("BEFORE-MAIN")  # buffered (stdout is a pipe): must still come out
        main()
        print("AFTER-MAIN", flush=True)
""")


def _run(tmp_path, explicit=False, **env):
    missing = tmp_path / "no_such_dive"
    try:
        return subprocess.run([sys.executable, "-c", CODE, str(missing), str(tmp_path / "out"),
                               "1" if explicit else "0"], capture_output=True, text=True,
                              timeout=300, env={**os.environ, **env})
    except OSError as exc:  # pragma: no cover
        pytest.skip(f"cannot start a subprocess: {exc}")


def test_run_as_program_exits_at_once_with_its_status_and_output(tmp_path):
    r = _run(tmp_path)
    assert r.returncode == 1, (r.stdout, r.stderr)  # one recording failed
    assert "no_such_dive" in r.stderr and "no such dive folder" in r.stderr, r.stderr
    assert "BEFORE-MAIN" in r.stdout
    assert "AFTER-MAIN" not in r.stdout and "ATEXIT-RAN" not in r.stdout, r.stdout


def test_fast_exit_off_and_explicit_argv_return_normally(tmp_path):
    r = _run(tmp_path, FISHTRACK_FAST_EXIT="0")
    assert r.returncode == 0, r.stderr  # main returned; the -c script ended by itself
    assert "AFTER-MAIN" in r.stdout and "ATEXIT-RAN" in r.stdout, r.stdout
    r = _run(tmp_path, explicit=True)
    assert r.returncode == 0, r.stderr
    assert "RETURNED 1" in r.stdout and "ATEXIT-RAN" in r.stdout, r.stdout
