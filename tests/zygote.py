"""Run `python -m mcrender ...` and `python experiments/x.py ...` as processes that skip the
seconds of importing torch: a zygote imports mcrender once, then forks a child per command.

The suite runs ~60 such commands; a fresh interpreter spends ~2 s of CPU importing torch before
each one (most of a CLI test's time). A forked child is a real process of its own (its own state,
cwd, environment, stdout, stderr and exit status, atexit handlers run), started from an
interpreter that has imported mcrender and done nothing else; what a command changes dies with
its child. Where `fork` does not exist, each command is a fresh interpreter as before.

    >>> r = run_cli(["render", "scene.yaml", "--spp", "2"], cwd=ROOT)   # a CompletedProcess
    >>> r.returncode, r.stdout, r.stderr

Unlike a fresh `python experiments/x.py`, whose `import mcrender` finds the installed package, a
script run through the zygote uses the zygote's (ROOT's) mcrender: the same code in this suite.
The zygote itself: `python tests/zygote.py ROOT` imports ROOT's mcrender (ROOT first on sys.path,
like `python -m` from ROOT) and reads one JSON request per line on stdin: {argv, cwd, env, out,
err, timeout}; it answers one JSON line {code} per request.
"""
from __future__ import annotations

import atexit
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]  # the repository the tests test
# environment variables read when the interpreter, torch or OpenMP load: a command whose values
# differ from a zygote's gets its own zygote
STARTUP_ENV = ("PYTHON", "OMP_", "GOMP_", "KMP_", "MKL_", "TORCH", "LD_", "CUDA", "NUMEXPR")
_zygotes: dict = {}


@atexit.register
def _close_all():
    for z in _zygotes.values():
        if z.poll() is None:
            z.stdin.close()
            try:
                z.wait(timeout=10)
            except subprocess.TimeoutExpired:
                z.kill()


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
    fresh = lambda: subprocess.run([sys.executable, *argv], cwd=cwd, env=env, capture_output=True,  # noqa: E731
                                   text=True, timeout=timeout)
    if not hasattr(os, "fork"):
        return fresh()
    key = (root, tuple(sorted((k, v) for k, v in env.items() if k.startswith(STARTUP_ENV))))
    z = _zygotes.get(key)
    if z is None or z.poll() is not None:
        z = _zygotes[key] = subprocess.Popen([sys.executable, __file__, root], cwd=root, env=env, text=True,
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
        if code == "no fork":  # (the zygote runs threads now: forking it would not be safe)
            return fresh()
        if code == "timeout":
            raise subprocess.TimeoutExpired([sys.executable, *argv], timeout)
        read = lambda p: Path(p).read_text(encoding="utf-8", errors="replace")  # noqa: E731
        return subprocess.CompletedProcess([sys.executable, *argv], code, read(out), read(err))


def run_cli(args, cwd, **kw) -> subprocess.CompletedProcess:
    """`python -m mcrender *args` in cwd (see run_python)."""
    return run_python(["-m", "mcrender", *args], cwd, **kw)


# ------------------------------------ the zygote ------------------------------------


def _child(req, startup_output) -> int:
    """Run one request in this (forked) process; its exit status."""
    import runpy
    import signal
    import threading
    import traceback
    os.chdir(req["cwd"])
    os.environ.clear()
    os.environ.update(req["env"])
    for fd, path in ((1, req["out"]), (2, req["err"])):
        f = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.write(f, startup_output[fd])  # (what importing printed, as a fresh process would)
        os.dup2(f, fd)
        os.close(f)
    null = os.open(os.devnull, os.O_RDONLY)  # (fd 0 is the zygote's request pipe)
    os.dup2(null, 0)
    os.close(null)
    sys.stdin = open(0, closefd=False)
    argv = req["argv"]
    code = 0
    interrupted = False
    try:
        if argv[0] == "-m":  # python -m mcrender ...: sys.path[0] is the cwd, mcrender/__main__.py runs
            sys.argv = ["-m", *argv[2:]]
            sys.path[0] = os.getcwd()
            runpy.run_module("mcrender", run_name="__main__", alter_sys=True)
        else:  # python script.py ...: sys.path[0] is the script's folder
            sys.argv = list(argv)
            sys.path[0] = os.path.dirname(os.path.abspath(argv[0]))
            runpy.run_path(os.path.abspath(argv[0]), run_name="__main__")
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        if not isinstance(exc.code, (int, type(None))):
            print(exc.code, file=sys.stderr)
    except KeyboardInterrupt:  # (the interpreter prints it, then dies of SIGINT)
        traceback.print_exc()
        interrupted = True
    except BaseException:  # (what the interpreter does with an uncaught exception)
        traceback.print_exc()
        code = 1
    try:  # the interpreter's shutdown: join non-daemon threads, then atexit handlers
        threading._shutdown()
        atexit._run_exitfuncs()
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
    if interrupted:
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGINT)
    return code if isinstance(code, int) else 1


def _import_capturing_output(root: str) -> dict:
    """Import mcrender.cli (torch, the registries and the built-in plugins) once; what the import
    wrote to fds 1 and 2, which each child writes first, as a fresh process would have."""
    sys.path[0] = root
    saved, files = {}, {}
    for fd in (1, 2):
        sys.stdout.flush(), sys.stderr.flush()
        saved[fd], files[fd] = os.dup(fd), tempfile.TemporaryFile()
        os.dup2(files[fd].fileno(), fd)
    try:
        import mcrender.cli  # noqa: F401
    finally:
        sys.stdout.flush(), sys.stderr.flush()
        for fd in (1, 2):
            os.dup2(saved[fd], fd)
            os.close(saved[fd])
    out = {}
    for fd, f in files.items():
        f.seek(0)
        out[fd] = f.read()
        f.close()
    return out


def _wait(pid: int, timeout: float):
    """The child's exit status, or "timeout" (then it is killed)."""
    import select
    try:
        fd = os.pidfd_open(pid)
    except (AttributeError, OSError):
        fd = None
    if fd is not None:
        ready = select.select([fd], [], [], timeout)[0]
        os.close(fd)
        if ready:
            return os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])
    else:
        import time
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                return os.waitstatus_to_exitcode(status)
            time.sleep(0.05)
    os.kill(pid, 9)
    os.waitpid(pid, 0)
    return "timeout"


def _threads() -> int:
    return len(os.listdir("/proc/self/task")) if os.path.isdir("/proc/self/task") else 0


def _serve(root: str) -> None:
    startup_output = _import_capturing_output(root)
    import torch
    threads = _threads()  # (importing torch starts one helper thread, as before any fork torch makes)
    for line in sys.stdin:
        req = json.loads(line)
        # fork is safe while this process is as the import left it: no OpenMP pool, no CUDA context
        if _threads() > threads or torch.cuda.is_initialized():
            code = "no fork"
        else:
            pid = os.fork()
            if pid == 0:
                code = 1
                try:
                    code = _child(req, startup_output)
                finally:
                    os._exit(code & 0xFF)
            code = _wait(pid, float(req.get("timeout") or 600))
        sys.stdout.write(json.dumps({"code": code}) + "\n")
        sys.stdout.flush()


if __name__ == "__main__":
    _serve(sys.argv[1])
