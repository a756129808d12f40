"""The README and the docs cannot rot: every command in the bash blocks of README.md, docs/guide.md and
docs/deployment.md (in that order, in one folder) and the README's Python API block run here, with tiny sizes
(the substitutions below shrink them; they change sizes, never the commands' meaning). Commands too expensive
for this test or needing what is not here (a GPU, several machines) sit in ```text blocks."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
GUIDE = ROOT / "docs" / "guide.md"
#: the pages whose bash blocks run, in this order (each uses what the ones before it wrote)
PAGES = (README, GUIDE, ROOT / "docs" / "deployment.md")

#: flag -> tiny value; applied to every command that has the flag.
TINY = {
    "--scenes": "1", "--images-per-scene": "2", "--iterations": "2", "--batch-size": "2",
    "--nproc_per_node": "2", "--minutes": "0.05",
}
#: extra flags per subcommand so that each runs small and on the CPU.
EXTRA = {
    "synth": ["--width", "160", "--height", "120", "--distractors", "1", "--no-progress"],
    "train": ["--preset", "small", "--workers", "0", "--device", "cpu", "--no-progress", "--input-size", "64"],
    "ablate": ["--recipe", "cpu", "--preset", "small", "--input-size", "32", "--batch-size", "2", "--iterations",
               "2", "--study", "weighting", "--seeds", "1", "--no-vsd", "--threads", "1", "--jobs", "1",
               "--device", "cpu"],
    "demo": ["--iterations", "3", "--detector-iterations", "2", "--train-scenes", "1", "--val-scenes", "1",
             "--test-scenes", "1", "--images-per-scene", "2",
             "--test-images-per-scene", "2", "--width", "160", "--height", "120", "--batch-size", "2",
             "--workers", "0", "--loader-workers", "0", "--out", "demo-out"],
}
#: the multi-node example runs as one node on this machine.
MULTI_NODE = {"--nnodes": "1", "--master_addr": "127.0.0.1"}


def readme_blocks(lang: str, page: Path = README) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", page.read_text(), flags=re.S)


#: placeholders of the commands quoted inline in the README's text -> what the test provides.
PLACEHOLDERS = {"DATASET": "mydata", "img.png": "image.png", "fx,fy,cx,cy": "586,587,80,60",
                "boxes.json": "boxes.json"}


def page_commands(page: Path, inline: bool) -> list[list[str]]:
    """A page's bash blocks' commands in order, then (``inline``) the `hccepose ...` commands of its text."""
    commands = []
    for block in readme_blocks("bash", page):
        for line in block.splitlines():
            if line.startswith(("hccepose ", "torchrun ")):
                commands.append([PLACEHOLDERS.get(a, a) for a in shlex.split(line)])
    if inline:
        text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
        for quoted in re.findall(r"`(hccepose [^`]+)`", text):
            argv = [PLACEHOLDERS.get(a, a) for a in shlex.split(quoted)]
            if len(argv) > 2 or argv[1] == "demo":  # skip bare mentions such as `hccepose eval`
                commands.append(argv)
    return commands


def readme_commands() -> list[list[str]]:
    """The README's commands (bash blocks and inline), then the bash blocks of the other pages."""
    commands = page_commands(README, inline=True)
    for page in PAGES[1:]:
        commands += page_commands(page, inline=False)
    return commands


def subcommand(argv: list[str]) -> str | None:
    if argv[0] == "hccepose":
        return argv[1]
    return argv[argv.index("hccepose.cli") + 1] if "hccepose.cli" in argv else None


def shrink(argv: list[str]) -> list[str]:
    out = list(argv)
    after = out.index("hccepose.cli") + 1 if "hccepose.cli" in out else 1  # the subcommand's position
    sub = out[after] if after < len(out) and out[after] in EXTRA else None
    overrides = {**TINY, **(MULTI_NODE if "--nnodes" in out else {})}
    if "--shard" in out:  # N shards need at least N scenes: the block's own count stays
        del overrides["--scenes"]
    for i, arg in enumerate(out[:-1]):
        if arg in overrides:
            out[i + 1] = overrides[arg]
    if sub == "train" and "--preset" in out:  # tiny: the CPU preset instead of the paper's network
        i = out.index("--preset")
        del out[i : i + 2]
    if sub == "demo" and "--minutes" in out:
        i = out.index("--minutes")
        del out[i : i + 2]
    return out + EXTRA.get(sub, [])


def to_process(argv: list[str]) -> list[str]:
    bin_dir = Path(sys.executable).parent
    if argv[0] == "hccepose":
        return [sys.executable, "-m", "hccepose.cli", *argv[1:]]
    if argv[0] == "torchrun":
        return [str(bin_dir / "torchrun"), *argv[1:]]
    raise ValueError(argv)


def test_readme_lists_every_subcommand():
    """Every subcommand runs in one of the pages' commands and has its section in docs/guide.md."""
    from hccepose.cli import COMMANDS

    used = {subcommand(argv) for argv in readme_commands()}
    assert set(COMMANDS) - used == set()
    sections = set(re.findall(r"^## (\S+)$", GUIDE.read_text(), flags=re.M))
    assert set(COMMANDS) - sections == set()


@pytest.mark.slow
def test_readme_commands_run(tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    from hccepose.mesh import save_mesh
    from hccepose.synth.objects import builtin_object

    save_mesh(builtin_object("drill")[0], tmp_path / "my_part.ply")  # the README's "my_part.ply"
    # the single-image example's inputs, from the test split the commands write
    (tmp_path / "boxes.json").write_text('[{"obj_id": 1, "bbox": [40, 30, 60, 50], "score": 1.0}]')
    for argv in readme_commands():
        if "image.png" in argv and not (tmp_path / "image.png").exists():
            import shutil

            shutil.copy(next((tmp_path / "mydata" / "test").glob("*/rgb/*.png")), tmp_path / "image.png")
        cmd = to_process(shrink(argv))
        proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
        output = f"--- stdout\n{proc.stdout[-3000:]}\n--- stderr\n{proc.stderr[-3000:]}"
        assert proc.returncode == 0, f"{' '.join(argv)}\n{output}"
    assert (tmp_path / "preds" / "scores.json").is_file()
    assert (tmp_path / "preds" / "report" / "index.html").is_file()
    assert (tmp_path / "demo-out" / "report" / "index.html").is_file()
    # the Python API block, against what the commands above wrote
    for block in readme_blocks("python"):
        proc = subprocess.run([sys.executable, "-c", block], cwd=tmp_path, env=env, capture_output=True, text=True,
                              timeout=300)
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert "1 " in proc.stdout
