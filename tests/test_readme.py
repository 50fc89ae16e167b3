"""The README as a new user reads it: its Quick start runs as written in a fresh shell, and no
user-facing text cites internal documents or issue numbers."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time

import pytest

from conftest import REPO

INTERNAL = re.compile(r"\bSPEC\b|\b[Ii]ssue #?\d+\b")
USER_FACING = ["README.md", "Makefile", "docs", "src", "conf"]


def section_commands(readme: str, title: str) -> list[str]:
    """The command lines of the ```bash blocks of section `## title` (comments and blank lines dropped)."""
    body = readme.split(f"\n## {title}\n", 1)[1].split("\n## ", 1)[0]
    lines = []
    for block in re.findall(r"```bash\n(.*?)```", body, re.S):
        lines += [ln.split("  #")[0].strip() for ln in block.splitlines() if ln.strip() and ln[0] != "#"]
    return lines


def test_the_install_section_activates_the_environment_and_make_says_so():
    readme = (REPO / "README.md").read_text()
    install = section_commands(readme, "Install and run the demo")
    assert install[:2] == ["make install", ". .venv/bin/activate"]
    dry = subprocess.run(["make", "-n", "install", "VENV=/nonexistent/venv"], cwd=REPO, capture_output=True,
                         text=True, check=True).stdout
    assert ". /nonexistent/venv/bin/activate" in dry and "--quiet" not in dry and "== install [" in dry


SHIM = """#!/bin/bash
# stands in for python in the Makefile's install recipe: makes the venv folder, says which torch it has
if [ "$1" = -m ] && [ "$2" = venv ]; then mkdir -p "$3/bin" && cp "$0" "$3/bin/python"; exit 0; fi
if [ "$1" = -c ]; then echo "$SHIM_CUDA"; fi
"""


@pytest.mark.parametrize("cuda", ["", "13.0"])
def test_make_install_ends_with_one_activate_line_after_any_cuda_warning(tmp_path, cuda):
    """The install recipe's own shell logic, its pip and venv steps stubbed (a real install is CI's)."""
    shim = tmp_path / "python3"
    shim.write_text(SHIM)
    shim.chmod(0o755)
    (tmp_path / "pyproject.toml").touch()
    shutil.copy(REPO / "Makefile", tmp_path / "Makefile")
    # not activated, and not a sub-make of `make test` (whose MAKEFLAGS would print "Entering directory")
    drop = {"VIRTUAL_ENV", "MAKEFLAGS", "MFLAGS", "MAKELEVEL"}
    env = {k: v for k, v in os.environ.items() if k not in drop} | {"SHIM_CUDA": cuda}
    make = ["make", "--no-print-directory", "install", f"PYTHON={shim}", "VENV=venv"]
    out = subprocess.run(make, cwd=tmp_path, env=env, capture_output=True, text=True,
                         check=True).stdout.splitlines()
    assert sum("venv/bin/activate" in ln for ln in out) == 1 and "venv/bin/activate" in out[-1]
    warned = [n for n, ln in enumerate(out) if ln.startswith("warning: this torch is the CUDA")]
    done = next(n for n, ln in enumerate(out) if ln.endswith("] done"))
    assert warned == ([done + 1] if cuda else [])


@pytest.mark.slow  # about 2 minutes on 2 busy cores (one DiagBiRNN-Skip smoke run, a report)
def test_quick_start_runs_as_written_in_a_fresh_shell(home, tmp_path):
    commands = section_commands((REPO / "README.md").read_text(), "Quick start")
    assert commands and all(c.startswith("python -m motorsweep") for c in commands)
    clone = tmp_path / "clone"
    for name in ("src", "conf"):
        shutil.copytree(REPO / name, clone / name, symlinks=True)
    for name in ("README.md", "pyproject.toml", "Makefile"):
        shutil.copy(REPO / name, clone / name)
    (clone / ".venv").symlink_to((REPO / ".venv").resolve())  # reuse the installed environment
    work = tmp_path / "home"
    shutil.copytree(home / "data", work / "data")  # the tiny dataset, already made: the step is then instant
    script = f"set -e\ncd {clone}\n. .venv/bin/activate\n" + "\n".join(commands) + "\n"
    # A fresh login shell: only what a new terminal has, plus the clone's sources (the shared .venv's
    # editable install points at another checkout) and an output root in the test's folder.
    env = {"HOME": str(tmp_path), "PATH": "/usr/local/bin:/usr/bin:/bin", "MOTORSWEEP_HOME": str(work),
           "PYTHONPATH": str(clone / "src"), "LANG": os.environ.get("LANG", "C.UTF-8")}
    t0 = time.perf_counter()
    proc = subprocess.run(["bash", "-lc", script], env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    assert (work / "mlflow.db").is_file() and (work / "reports" / "index.html").is_file()
    assert "read 1 run (" in proc.stdout
    print(f"quick start: {time.perf_counter() - t0:.1f} s")


def test_no_user_facing_text_cites_internal_documents_or_issue_numbers(tmp_path):
    hits = []
    for top in USER_FACING:
        path = REPO / top
        for file in [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file()):
            generated = "__pycache__" in file.parts or any(p.endswith(".egg-info") for p in file.parts)
            if generated or file.suffix in (".pyc", ".png", ".pdf"):
                continue
            for n, line in enumerate(file.read_text(errors="replace").splitlines(), 1):
                if INTERNAL.search(line):
                    hits.append(f"{file.relative_to(REPO)}:{n}: {line.strip()}")
    # and what the report writes, on an empty store (every "missing" note shows)
    out = tmp_path / "report"
    subprocess.run([sys.executable, "-m", "motorsweep.report", "--tracking-uri",
                    f"sqlite:///{tmp_path / 'mlflow.db'}", "--out", str(out)], cwd=REPO, check=True,
                   capture_output=True, env=dict(os.environ, MOTORSWEEP_HOME=str(tmp_path)))
    for file in sorted(out.glob("*.md")) + sorted(out.glob("*.html")):
        hits += [f"{file.name}: {ln.strip()}" for ln in file.read_text().splitlines() if INTERNAL.search(ln)]
    assert not hits, "\n".join(hits)


def test_the_config_yaml_header_and_the_readme_name_every_config_group_and_its_options():
    conf = REPO / "conf"
    groups = {p.name for p in conf.iterdir() if p.is_dir() and p.name != "hydra"} | {"hydra/launcher"}
    header = (conf / "config.yaml").read_text().split("\ndefaults:", 1)[0]
    listed = dict(re.findall(r"^#   (\S+) {2,}(.+)$", header, re.M))
    assert set(listed) == groups
    for group, text in listed.items():
        options = sorted(p.stem for p in (conf / group).glob("*.yaml"))
        names = re.match(r"[a-z_0-9]+(?:, [a-z_0-9]+)*", text).group(0).split(", ")
        if names[0] in options:  # an enumerated group: every option, nothing else
            assert sorted(names) == options, group
    paragraph = (REPO / "README.md").read_text().split("\nConfig groups (`conf/`", 1)[1].split("\n\n", 1)[0]
    assert {g for g in groups if f"`{g}`" not in paragraph} == set()
