"""Every command in the README's code blocks runs, in order, from a copy of the repository, with
small spp / resolution overrides (so each step's output is the next one's input, as a user would
chain them). Python code blocks run too, on a small film."""
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.zygote import run_python

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
SMALL = ["--resolution", "16", "16"]


def shell_commands():
    """`mcrender ...` and `python experiments/...` lines of the indented code blocks."""
    out = []
    for line in README.splitlines():
        if line.startswith("    mcrender ") or line.startswith("    python experiments/"):
            out.append(line.split("  #")[0].strip())
    return out


def _drop(args, flag, n):
    """args without `flag` and the n values after it (n = None: all values up to the next flag)."""
    out, i = [], 0
    while i < len(args):
        if args[i] == flag:
            i += 1
            k = 0
            while i < len(args) and not args[i].startswith("--") and (n is None or k < n):
                i, k = i + 1, k + 1
            continue
        out.append(args[i])
        i += 1
    return out


def shrink(cmd: str) -> list:
    """The command with small settings."""
    args = shlex.split(cmd)
    if args[0] == "python":
        args[0] = sys.executable
        if args[1].endswith("mis_1d.py"):
            return args + ["--n", "20000"]
        if args[1].endswith("stability.py"):
            return args + ["--quick", "--n", "2000"]
        return args + ["--iterations", "1", "--spp", "1", "--reference-spp", "2", "--resolution", "12", "12"]
    sub = args[1]
    if sub in ("render", "reference"):
        args = _drop(_drop(args, "--spp", 1), "--resolution", 2)
        return [sys.executable, "-m"] + args + ["--spp", "2" if sub == "render" else "4"] + SMALL
    if sub == "study":
        for flag in ("--spp", "--seeds", "--resolution", "--reference-spp"):
            args = _drop(args, flag, None)
        return [sys.executable, "-m"] + args + ["--spp", "1", "--seeds", "1", "--reference-spp", "4"] + SMALL
    return [sys.executable, "-m"] + args


def python_blocks():
    blocks = re.findall(r"```python\n(.*?)```", README, re.S)
    return [b for b in blocks if not re.search(r"^\s*\.\.\.", b, re.M)]  # not the elided sketches


@pytest.fixture(scope="module")
def clone(tmp_path_factory):
    """The repository's files (tracked, and untracked ones git does not ignore) in a fresh folder."""
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                           capture_output=True, text=True, check=True).stdout.split("\n")
    dst = tmp_path_factory.mktemp("clone")
    for f in filter(None, files):
        src = ROOT / f
        if src.is_file():
            (dst / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / f)
    return dst


def test_readme_lists_the_journey():
    cmds = shell_commands()
    assert any(c.startswith("mcrender reference") and "--out outputs/reference.exr" in c for c in cmds)
    assert any(c.startswith("mcrender evaluate outputs/run.exr outputs/reference.exr") for c in cmds)


@pytest.mark.slow
def test_every_readme_command_runs_in_order(clone):
    for cmd in shell_commands():
        args = shrink(cmd)
        r = run_python(args[1:], cwd=clone, root=clone)  # (a process forked from one that imported mcrender)
        assert r.returncode == 0, (cmd, " ".join(args), r.stderr[-2000:])


@pytest.mark.parametrize("k", range(len(python_blocks())))
def test_readme_python_blocks_run(clone, k):
    code = python_blocks()[k]
    code = code.replace("256, 256", "16, 16")
    # a small film for every scene the block loads
    code = re.sub(r"^(\s*)(scene = load_scene\((.*)\))$", r"\1\2\n\1scene.camera.set_resolution(16, 16)", code,
                  flags=re.M)
    code = code.replace("torch.arange(64 * 64)", "torch.arange(16 * 16)").replace("(64 * 64, 2)", "(16 * 16, 2)")
    r = subprocess.run([sys.executable, "-c", "import torch\n" + code], cwd=clone, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, (code, r.stderr[-2000:])
