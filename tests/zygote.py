"""Run `python -m mcrender ...` and `python experiments/x.py ...` as processes that skip the
seconds of importing torch: a zygote imports mcrender once, then forks a child per command.

The suite runs ~60 such commands; a fresh interpreter spends ~2 s of CPU importing torch before
each one (most of a CLI test's time). A forked child is a real process of its own (its own state,
cwd, environment, stdout, stderr and exit status, atexit handlers run), started from an
interpreter that has imported mcrender and done nothing else; what a command changes dies with
its child. Where `fork` does not exist, each command is a fresh interpreter as before.

    >>> r = run_cli(["render", "scene.yaml", "--spp", "2"], cwd=ROOT)   # a CompletedProcess
    >>> r.returncode, r.stdout, r.stderr

The zygote itself: `python tests/zygote.py ROOT` imports ROOT's mcrender (ROOT first on sys.path,
like `python -m` from ROOT) and reads one JSON request per line on stdin: {argv, cwd, env, out,
err, timeout}; it answers one JSON line {code} per request.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]  # the repository the tests test
_zygotes: dict = {}


def _command(argv):
    """argv of a `python` command line after the interpreter: ['-m', 'mcrender', ...] or
    ['path/script.py', ...]."""
    if argv[:2] == ["-m", "mcrender"] or (argv and argv[0].endswith(".py")):
        return argv
    raise ValueError(f"the zygote runs `-m mcrender ...` or `script.py ...`, not {argv!r}")


def run_python(argv, cwd, root=None, env=None, timeout=600) -> subprocess.CompletedProcess:
    """`python *argv` in cwd (argv: ['-m', 'mcrender', ...] or ['script.py', ...]), through the
    zygote of `root` (the folder whose mcrender it imports: default, the repository of these
    tests)."""
    argv = [str(a) for a in _command(list(argv))]
    env = dict(os.environ if env is None else env)
    root = str(Path(root or ROOT).resolve())
    if not hasattr(os, "fork"):
        return subprocess.run([sys.executable, *argv], cwd=cwd, env=env, capture_output=True, text=True,
                              timeout=timeout)
    z = _zygotes.get(root)
    if z is None or z.poll() is not None:
        z = _zygotes[root] = subprocess.Popen([sys.executable, "-u", __file__, root], cwd=root, text=True,
                                              stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    with tempfile.TemporaryDirectory(prefix="zygote-") as d:
        out, err = os.path.join(d, "out"), os.path.join(d, "err")
        z.stdin.write(json.dumps({"argv": argv, "cwd": str(cwd), "env": env, "out": out, "err": err,
                                  "timeout": timeout}) + "\n")
        z.stdin.flush()
        line = z.stdout.readline()
        if not line:
            raise RuntimeError(f"the zygote of {root} died (exit {z.wait()})")
        code = json.loads(line)["code"]
        if code == "timeout":
            raise subprocess.TimeoutExpired([sys.executable, *argv], timeout)
        read = lambda p: Path(p).read_text(encoding="utf-8", errors="replace")  # noqa: E731
        return subprocess.CompletedProcess([sys.executable, *argv], code, read(out), read(err))


def run_cli(args, cwd, **kw) -> subprocess.CompletedProcess:
    """`python -m mcrender *args` in cwd (see run_python)."""
    return run_python(["-m", "mcrender", *args], cwd, **kw)


# ------------------------------------ the zygote ------------------------------------


def _child(req) -> int:
    """Run one request in this (forked) process; its exit status."""
    import atexit
    import runpy
    import traceback
    os.chdir(req["cwd"])
    os.environ.clear()
    os.environ.update(req["env"])
    for fd, path in ((1, req["out"]), (2, req["err"])):
        f = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(f, fd)
        os.close(f)
    null = os.open(os.devnull, os.O_RDONLY)  # (fd 0 is the zygote's request pipe)
    os.dup2(null, 0)
    os.close(null)
    sys.stdin = open(0, closefd=False)
    argv = req["argv"]
    code = 0
    try:
        if argv[0] == "-m":  # python -m mcrender ...: sys.path[0] is the cwd
            sys.argv = [os.path.abspath("mcrender/__main__.py"), *argv[2:]]
            sys.path[0] = os.getcwd()
            from mcrender.cli import main
            code = main(argv[2:])
        else:  # python script.py ...: sys.path[0] is the script's folder
            sys.argv = list(argv)
            sys.path[0] = os.path.dirname(os.path.abspath(argv[0]))
            runpy.run_path(argv[0], run_name="__main__")
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        if not isinstance(exc.code, (int, type(None))):
            print(exc.code, file=sys.stderr)
    except BaseException:  # (what the interpreter does with an uncaught exception)
        traceback.print_exc()
        code = 1
    try:
        atexit._run_exitfuncs()
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
    return code if isinstance(code, int) else 1


def _serve(root: str) -> None:
    import time
    sys.path[0] = root
    import mcrender.cli  # noqa: F401  (torch, the registries and the built-in plugins, once)
    for line in sys.stdin:
        req = json.loads(line)
        pid = os.fork()
        if pid == 0:
            code = 1
            try:
                code = _child(req)
            finally:
                os._exit(code & 0xFF)
        deadline = time.monotonic() + float(req.get("timeout") or 600)
        while True:
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                code = os.waitstatus_to_exitcode(status)
                break
            if time.monotonic() > deadline:
                os.kill(pid, 9)
                os.waitpid(pid, 0)
                code = "timeout"
                break
            time.sleep(0.005)
        sys.stdout.write(json.dumps({"code": code}) + "\n")
        sys.stdout.flush()


if __name__ == "__main__":
    _serve(sys.argv[1])
