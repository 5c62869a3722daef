"""The validation pages' figures are as new as the code they describe, or say why not.

Every page in docs/validation/ (but the index) carries the header benchmarks/validation_page.py
writes: the commit its figures come from, the command, and the paths whose later changes make
the figures stale. A commit after that one (on any branch merged since: ``git rev-list X..HEAD``)
that changes those paths fails here unless the page names it as accepted, with a reason, or the
page tolerates that many (``stale_after``). No runs: the pages' text and ``git log`` only.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted(p for p in (ROOT / "docs" / "validation").glob("*.md") if p.name != "index.md")
GENERATED = re.compile(r"^<!-- generated: (.*?) -->$", re.MULTILINE)
ACCEPTED = re.compile(r"^<!-- accepted: (.*?) -->$", re.MULTILINE)
FIELD = re.compile(r'(\w+)=(?:"([^"]*)"|(\S+))')
SHA = re.compile(r"[0-9a-f]{40}")
HOW_TO = ("regenerate the page with its command (and commit it), or, if the change cannot move its "
          "figures, add '<!-- accepted: commit=<sha> reason=\"...\" -->' under its header "
          "(docs/developer/testing.md, 'Validation pages')")


def _fields(text: str) -> dict[str, str]:
    return {m[1]: m[2] if m[2] is not None else m[3] for m in FIELD.finditer(text)}


def read_header(text: str) -> dict:
    """The page's header: commit, command, paths (a list), stale_after (int), accepted
    ({sha: reason}) and known_stale (a reason, or None)."""
    found = GENERATED.findall(text)
    if len(found) != 1:
        raise ValueError(f"{len(found)} '<!-- generated: ... -->' lines, need exactly one")
    fields = _fields(found[0])
    missing = {"commit", "command", "paths"} - set(fields)
    if missing:
        raise ValueError(f"header lacks {sorted(missing)}: {found[0]}")
    accepted = {}
    for line in ACCEPTED.findall(text):
        entry = _fields(line)
        if not entry.get("commit") or not entry.get("reason", "").strip():
            raise ValueError(f"accepted line needs commit=<sha> and a non-empty reason=\"...\": {line}")
        accepted[entry["commit"]] = entry["reason"]
    return {"commit": fields["commit"], "command": fields["command"], "paths": fields["paths"].split(),
            "stale_after": int(fields.get("stale_after", 0)), "accepted": accepted,
            "known_stale": fields.get("known_stale")}


def _git(repo: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True)


def stale_commits(repo: Path, head: dict) -> list[str]:
    """'sha subject' of each commit reachable from HEAD but not from the page's commit that
    changes the page's paths and that the page does not accept (merge commits not counted: the
    commits they bring in are)."""
    listed = _git(repo, "rev-list", "--no-merges", f"{head['commit']}..HEAD", "--", *head["paths"])
    if listed.returncode:
        raise RuntimeError(listed.stderr.strip())
    accepted = set()
    for sha in head["accepted"]:
        full = _git(repo, "rev-parse", "--verify", "--quiet", f"{sha}^{{commit}}").stdout.strip()
        accepted.add(full or sha)
    later = [sha for sha in listed.stdout.split() if sha not in accepted]
    return [_git(repo, "log", "-1", "--format=%h %s", sha).stdout.strip()[:80] for sha in later]


def judge(repo: Path, head: dict) -> str | None:
    """Why the page's figures are stale in ``repo`` (None: they are not)."""
    commit = head["commit"]
    if _git(repo, "cat-file", "-e", f"{commit}^{{commit}}").returncode:
        return f"commit {commit} is not in this repository's history"
    if _git(repo, "merge-base", "--is-ancestor", commit, "HEAD").returncode:
        return f"commit {commit} is not an ancestor of HEAD (rebased or from another branch)"
    later = stale_commits(repo, head)
    if len(later) > head["stale_after"]:
        return (f"{len(later)} later commit(s) change {' '.join(head['paths'])} (the page tolerates "
                f"{head['stale_after']} unnamed): " + "; ".join(later[:5]) + ("; ..." if len(later) > 5 else ""))
    return None


def _history_reason() -> str | None:
    if shutil.which("git") is None:
        return "git is not installed"
    if _git(ROOT, "rev-parse", "--git-dir").returncode:
        return "not a git checkout (no history to judge the pages by)"
    if _git(ROOT, "rev-parse", "--is-shallow-repository").stdout.strip() == "true":
        return "shallow clone: the pages' commits may be missing (fetch with --unshallow)"
    return None


@pytest.mark.parametrize("page", PAGES, ids=[p.stem for p in PAGES])
def test_page_header_is_complete(page):
    text = page.read_text()
    head = read_header(text)
    assert SHA.fullmatch(head["commit"]), \
        f"{page.name}: commit={head['commit']} is not a full sha of committed code (+dirty: generated from uncommitted changes)"
    assert head["command"].startswith("python benchmarks/"), f"{page.name}: command={head['command']}"
    script = ROOT / head["command"].split()[1]
    assert script.is_file(), f"{page.name}: {script.relative_to(ROOT)} does not exist"
    for path in head["paths"]:
        assert (ROOT / path).is_dir(), f"{page.name}: paths names {path}, which is not a folder"
    assert head["commit"][:10] in text.replace(GENERATED.search(text)[0], ""), \
        f"{page.name}: the visible header does not name commit {head['commit'][:10]}"


@pytest.mark.parametrize("page", PAGES, ids=[p.stem for p in PAGES])
def test_page_figures_are_not_stale(page):
    reason = _history_reason()
    if reason:
        pytest.skip(reason)
    head = read_header(page.read_text())
    stale = judge(ROOT, head)
    if stale and head["known_stale"]:
        pytest.xfail(f"{page.name} is declared stale ({head['known_stale']}): {stale}")
    assert stale is None, f"{page.name}: {stale}. To fix: {HOW_TO}."
    assert not head["known_stale"], f"{page.name} declares known_stale but its figures are current: drop it"


# The rule itself, on a throwaway repository.

@pytest.fixture
def repo(tmp_path):
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    def git(*args):
        done = _git(tmp_path, *args)
        assert done.returncode == 0, done.stderr
        return done.stdout.strip()
    git("init", "-q", "-b", "main")
    git("config", "user.email", "t@example.org")
    git("config", "user.name", "t")
    def change(path, subject):
        (tmp_path / path).parent.mkdir(parents=True, exist_ok=True)
        with open(tmp_path / path, "a") as fh:
            fh.write(subject + "\n")
        git("add", path)
        git("commit", "-q", "-m", subject)
        return git("rev-parse", "HEAD")
    change("pkg/solvers/a.py", "first")
    return tmp_path, git, change


def _head(commit, accepted=None, stale_after=0):
    return {"commit": commit, "paths": ["pkg/solvers", "pkg/optim"], "stale_after": stale_after,
            "accepted": accepted or {}, "known_stale": None}


def test_rule_fails_on_a_later_solver_change_unless_accepted(repo):
    tmp, git, change = repo
    page_commit = git("rev-parse", "HEAD")
    change("docs/x.md", "prose only")
    assert judge(tmp, _head(page_commit)) is None
    later = change("pkg/optim/b.py", "a new step rule")
    assert "a new step rule" in judge(tmp, _head(page_commit))
    assert judge(tmp, _head(page_commit, accepted={later[:9]: "cannot move the figures"})) is None
    assert judge(tmp, _head(page_commit, stale_after=1)) is None


def test_rule_counts_changes_merged_from_another_branch(repo):
    tmp, git, change = repo
    git("checkout", "-q", "-b", "pages")
    page_commit = change("docs/x.md", "page generated")
    git("checkout", "-q", "main")
    change("pkg/solvers/a.py", "main's solver change")
    git("merge", "-q", "--no-ff", "-m", "merge pages", "pages")
    assert "main's solver change" in judge(tmp, _head(page_commit))


def test_rule_refuses_unknown_and_unrelated_commits(repo):
    tmp, git, change = repo
    assert "not in this repository" in judge(tmp, _head("0" * 40))
    base = git("rev-parse", "HEAD")
    git("checkout", "-q", "-b", "side")
    side = change("pkg/solvers/a.py", "on a side branch")
    git("checkout", "-q", "main")
    assert "not an ancestor" in judge(tmp, _head(side))
    assert judge(tmp, _head(base)) is None


def test_header_parsing():
    text = ('# T\n<!-- generated: commit=' + "a" * 40 + ' command="python benchmarks/x.py --set a=1" '
            'paths="deto_lammps/solvers deto_lammps/optim" stale_after=0 -->\n'
            '<!-- accepted: commit=abc123 reason="docstring only" -->\n')
    head = read_header(text)
    assert head["command"] == "python benchmarks/x.py --set a=1"
    assert head["paths"] == ["deto_lammps/solvers", "deto_lammps/optim"]
    assert head["accepted"] == {"abc123": "docstring only"}
    with pytest.raises(ValueError, match="non-empty reason"):
        read_header(text.replace('reason="docstring only"', 'reason=""'))
    with pytest.raises(ValueError, match="0 '<!-- generated"):
        read_header("# T\n")
