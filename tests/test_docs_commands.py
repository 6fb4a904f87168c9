"""The commands README.md and docs/*.md quote exist, every ``--flag`` they quote is accepted, and
their relative links lead to a file and heading that exist.

A quoted command is a line of a fenced code block, or an inline code span with arguments, that runs a softarm
console script (``softarm-experiment …``), ``ros2 run <pkg> <exe>``, ``ros2 launch <pkg> <file>``,
``python benchmarks/X.py`` or ``bash scripts/X.sh``. It exists when a setup.py declares the console
script (for ``ros2 run``: the package's own setup.py) or the file is there. Its flags are checked
against the command's own argparse parser: a child process calls each entry point with
``ArgumentParser.parse_args`` patched to hand back the parser instead of parsing, so nothing runs
and no ``--help`` text has to be scraped. Flags after ``--ros-args`` belong to ROS, and nodes
(``*_node``) take no flags of their own. ``run_main.sh`` passes its options to softarm-demo.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import runpy
import shlex
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
PACKAGES = sorted(p.parent.name for p in ROOT.glob("softarm_*/setup.py"))

pytestmark = pytest.mark.unit

FENCE = re.compile(r"^ {0,3}```.*?$\n(.*?)^ {0,3}```", re.M | re.S)
INLINE = re.compile(r"(?<!`)`([^`\n]+)`(?!`)")
STARTS = re.compile(r"^(softarm-[a-z]+|ros2 (run|launch)|python3? \S+\.py|bash scripts/)")
SEPARATORS = {"&&", "||", "|", ";", "&", "(", ")", "<", ">"}
PREFIXES = {"sudo", "exec", "time", "env"}
FLAG = re.compile(r"^\[?(--[a-z][a-z0-9-]*)")
SCRIPT_FLAGS_OF = {"scripts/run_main.sh": "softarm-demo"}  # the script passes its options on


@dataclass(frozen=True)
class Quoted:
    """One quoted command: where, which (a key into the tables below) and the flags it passes."""

    where: str
    command: str
    flags: tuple[str, ...] = ()
    launch_args: tuple[str, ...] = ()


def console_scripts() -> dict[str, tuple[str, str]]:
    """{script: (package, "module:function")} of every setup.py's console_scripts."""
    scripts = {}
    for setup in ROOT.glob("*/setup.py"):
        for name, target in re.findall(r'"([\w-]+) *= *([\w.]+:\w+)"', setup.read_text()):
            scripts[name] = (setup.parent.name, target)
    return scripts


SCRIPTS = console_scripts()
SUBCOMMANDS = {"softarm-bag": ("info", "features"), "softarm-identify": ("live", "bag", "excitation")}


# ------------------------------------------------------------------------------- the quotes


def snippets(text: str) -> Iterator[tuple[int, str]]:
    """(line number, shell line) of every code block line (continuations joined) and inline span."""
    for block in FENCE.finditer(text):
        first = text.count("\n", 0, block.start(1)) + 1
        pending, start = "", first
        for k, line in enumerate(block.group(1).splitlines()):
            if not pending:
                start = first + k
            if line.rstrip().endswith("\\"):
                pending += line.rstrip()[:-1] + " "
                continue
            yield start, pending + line
            pending = ""
    prose = FENCE.sub(lambda m: "\n" * m.group(0).count("\n"), text)
    for span in INLINE.finditer(prose):
        if STARTS.match(span.group(1)) and " " in span.group(1).strip():  # one word is a name
            yield text.count("\n", 0, span.start()) + 1, span.group(1)


def words(line: str) -> list[str]:
    lexer = shlex.shlex(line, posix=True, punctuation_chars=True)
    lexer.whitespace_split = True
    lexer.commenters = "#"
    try:
        return list(lexer)
    except ValueError:  # an unbalanced quote in an illustration: the plain words still count
        return line.split()


def commands(tokens: list[str]) -> Iterator[list[str]]:
    """The simple commands of one shell line, without env assignments and sudo/exec/time."""
    current: list[str] = []
    for t in [*tokens, ";"]:
        if t in SEPARATORS:
            if current:
                yield current
            current = []
        elif current or not (t in PREFIXES or re.match(r"^[A-Z_][A-Z0-9_]*=", t)):
            current.append(t)


def flags_of(args: list[str]) -> tuple[str, ...]:
    found = []
    for a in args:
        if a == "--ros-args":
            break
        m = FLAG.match(a)
        if m:
            found.append(m.group(1))
    return tuple(found)


def quoted(where: str, cmd: list[str]) -> Quoted | None:
    """The command a simple command quotes, or None when it is none of ours."""
    head, rest = cmd[0], cmd[1:]
    if head.startswith("softarm-"):
        sub = rest[0] if rest and rest[0] in SUBCOMMANDS.get(head, ()) else ""
        return Quoted(where, f"{head} {sub}".strip(), flags_of(rest[1:] if sub else rest))
    if head == "ros2" and len(rest) >= 3 and rest[0] == "run":
        exe = rest[2]
        flags = () if exe.endswith("_node") else flags_of(rest[3:])
        return Quoted(where, f"ros2 run {rest[1]} {exe}", flags)
    if head == "ros2" and len(rest) >= 3 and rest[0] == "launch":
        names = tuple(a.split(":=")[0] for a in rest[3:] if ":=" in a)
        return Quoted(where, f"ros2 launch {rest[1]} {rest[2]}", launch_args=names)
    if head in ("python", "python3") and rest and rest[0].endswith(".py"):
        return Quoted(where, rest[0], flags_of(rest[1:]))
    if head == "bash" and rest and rest[0].startswith("scripts/"):
        return Quoted(where, rest[0], flags_of(rest[1:]) if rest[0] in SCRIPT_FLAGS_OF else ())
    return None


def quotes_in(text: str, name: str) -> list[Quoted]:
    found = []
    for line, shell in snippets(text):
        for cmd in commands(words(shell)):
            q = quoted(f"{name}:{line}", cmd)
            if q is not None:
                found.append(q)
    return found


def all_quotes() -> list[Quoted]:
    return [q for doc in DOCS for q in quotes_in(doc.read_text(), str(doc.relative_to(ROOT)))]


# ------------------------------------------------------------------ what the commands accept


class _Captured(BaseException):
    """Raised by the patched parse_args: carries the parser the entry point built."""

    def __init__(self, parser: argparse.ArgumentParser) -> None:
        self.parser = parser


def parser_options(parser: argparse.ArgumentParser) -> dict[str, list[str]]:
    """{"": top-level options, "<sub>": top-level + that subcommand's options}."""
    top: list[str] = []
    subs: dict[str, argparse.ArgumentParser] = {}
    for action in parser._actions:
        top.extend(action.option_strings)
        if isinstance(action, argparse._SubParsersAction):
            subs.update(action.choices)
    found = {"": top}
    for name, sub in subs.items():
        found[name] = top + parser_options(sub)[""]
    return found


def capture(target: str) -> dict[str, list[str]]:
    """The options of a console script ("module:function") or a script file (a path)."""

    def grab(self: argparse.ArgumentParser, *args: object, **kwargs: object) -> None:
        raise _Captured(self)

    argparse.ArgumentParser.parse_args = grab  # type: ignore[method-assign,assignment]
    argparse.ArgumentParser.parse_known_args = grab  # type: ignore[method-assign,assignment]
    sys.argv = [target]
    try:
        if ":" in target:
            module, function = target.split(":")
            getattr(__import__(module, fromlist=[function]), function)()
        else:
            sys.path.insert(0, str(Path(target).resolve().parent))  # as `python script.py` does: its siblings import
            runpy.run_path(target, run_name="__main__")
    except _Captured as c:
        return parser_options(c.parser)
    raise AssertionError(f"{target} returned without parsing its command line")


def entry_point(command: str) -> str | None:
    """What to capture for a command key: "module:function", a script path, or None (no flags)."""
    command = SCRIPT_FLAGS_OF.get(command, command)
    script = command.split()[-1] if command.startswith("ros2 run ") else command.split()[0]
    if script in SCRIPTS:
        return SCRIPTS[script][1]
    return str(ROOT / command) if command.endswith(".py") else None


def options_of(commands_: set[str]) -> dict[str, dict[str, list[str]]]:
    """{entry point: options}, captured in one child process (entry points import what they like)."""
    targets = sorted({t for c in commands_ if (t := entry_point(c))})
    # the packages' sources first, as pytest.ini's pythonpath has them for this process
    path = [str(ROOT / p) for p in PACKAGES] + [p for p in [os.environ.get("PYTHONPATH", "")] if p]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(path)}
    out = subprocess.run(
        [sys.executable, __file__, *targets], capture_output=True, text=True, timeout=240, cwd=ROOT, env=env
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.splitlines()[-1])


# --------------------------------------------------------------------------------- the checks


def missing(q: Quoted) -> str | None:
    """Why a quoted command does not exist, or None."""
    c = q.command
    if c.startswith("softarm-"):
        return None if c.split()[0] in SCRIPTS else f"{q.where}: no setup.py declares `{c.split()[0]}`"
    if c.startswith("ros2 run "):
        _, _, pkg, exe = c.split()
        return None if SCRIPTS.get(exe, ("",))[0] == pkg else f"{q.where}: {pkg}/setup.py declares no `{exe}`"
    if c.startswith("ros2 launch "):
        _, _, pkg, name = c.split()
        return None if (ROOT / pkg / "launch" / name).is_file() else f"{q.where}: no {pkg}/launch/{name}"
    return None if (ROOT / c).is_file() else f"{q.where}: no file {c}"


def refused_flags(q: Quoted, options: dict[str, dict[str, list[str]]]) -> list[str]:
    target = entry_point(q.command)
    if not q.flags or target is None:
        return []
    sub = q.command.split()[1] if q.command.split()[0] in SUBCOMMANDS and " " in q.command else ""
    accepted = options[target][sub]
    return [f"{q.where}: `{q.command}` has no option {f}" for f in q.flags if f not in accepted]


def refused_launch_args(q: Quoted) -> list[str]:
    if not q.launch_args:
        return []
    from softarm_bringup.description import RIG_ARGUMENTS

    _, _, pkg, name = q.command.split()
    rig = re.search(r'launch_description\("(\w+)"\)', (ROOT / pkg / "launch" / name).read_text())
    assert rig, f"{name}: no launch_description(<rig>)"
    known = RIG_ARGUMENTS[rig.group(1)]
    return [f"{q.where}: {name} declares no launch argument {a}" for a in q.launch_args if a not in known]


def problems(quotes: list[Quoted]) -> list[str]:
    found = [m for q in quotes if (m := missing(q))]
    if found:
        return found
    options = options_of({q.command for q in quotes if q.flags})
    return [p for q in quotes for p in (*refused_flags(q, options), *refused_launch_args(q))]


# ---------------------------------------------------------------------------------- the links

LINK = re.compile(r"\]\(([^)\s]+)\)")


def anchors(text: str) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation dropped, spaces as hyphens."""
    found = set()
    for heading in re.findall(r"^#{1,6} +(.+?) *$", FENCE.sub("", text), re.M):
        slug = re.sub(r"[^\w\- ]", "", heading.lower()).replace(" ", "-")
        found.add(slug)
    return found


def shown(path: Path) -> str:
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else path.name


def broken_links(doc: Path) -> list[str]:
    """Relative links of a page whose file or heading does not exist."""
    broken = []
    text = doc.read_text()
    for target in LINK.findall(FENCE.sub("", text)):
        if re.match(r"^[a-z]+:", target):  # http(s):, mailto:
            continue
        path, _, anchor = target.partition("#")
        file = (doc.parent / path).resolve() if path else doc
        if not file.exists():
            broken.append(f"{shown(doc)}: no file {path}")
        elif anchor and file.suffix == ".md" and anchor not in anchors(file.read_text()):
            broken.append(f"{shown(doc)}: no heading #{anchor} in {shown(file)}")
    return broken


# ---------------------------------------------------------------------------------- the paths

PATH = re.compile(r"^(softarm_\w+|tests|benchmarks|scripts|ros_ws|docs)/[\w./-]*\w$")


def missing_paths(text: str, name: str) -> list[str]:
    """Repo paths quoted in inline code that do not exist. ``softarm_x/mod.py`` is short for
    ``softarm_x/softarm_x/mod.py`` (a package's module), as the pages write it."""
    found = []
    prose = FENCE.sub(lambda m: "\n" * m.group(0).count("\n"), text)
    for span in INLINE.finditer(prose):
        path = span.group(1)
        if not PATH.match(path) or "<" in path:
            continue
        package, _, rest = path.partition("/")
        if not ((ROOT / path).exists() or (ROOT / package / package / rest).exists()):
            found.append(f"{name}:{text.count(chr(10), 0, span.start()) + 1}: no {path}")
    return found


# ---------------------------------------------------------------------------------- the tests


def test_docs_quote_commands() -> None:
    """The parser finds the commands the pages are about (so the check below checks something)."""
    found = {q.command for q in all_quotes()}
    for expected in ("softarm-demo", "softarm-experiment", "scripts/run_tests.sh"):
        assert expected in found, sorted(found)


def test_every_quoted_command_and_flag_exists() -> None:
    assert problems(all_quotes()) == []


def test_every_quoted_path_exists() -> None:
    found = [m for doc in DOCS for m in missing_paths(doc.read_text(), str(doc.relative_to(ROOT)))]
    assert found == []
    assert missing_paths("`softarm_sim/pcc.py` `tests/conftest.py` `softarm_sim/gone.py`", "x.md") == [
        "x.md:1: no softarm_sim/gone.py"
    ]


def test_every_link_resolves() -> None:
    assert [b for doc in DOCS for b in broken_links(doc)] == []


def test_a_broken_link_fails(tmp_path: Path) -> None:
    (tmp_path / "other.md").write_text("# Other page\n\n## The `softarm-demo` part\n")
    page = tmp_path / "page.md"
    page.write_text(
        "# Page\n\n[ok](other.md#the-softarm-demo-part) [self](#page) [web](https://example.org)\n"
        "[gone](missing.md) [no heading](other.md#nothing) [here](#nowhere)\n"
    )
    assert broken_links(page) == [
        "page.md: no file missing.md",
        "page.md: no heading #nothing in other.md",
        "page.md: no heading #nowhere in page.md",
    ]


SYNTHETIC = """
Some prose with `softarm-experiment --quick` inline.

```bash
softarm-experiment --quick --out runs/q \\
    --no-such-flag 3          # continuation line
ros2 run softarm_sim sim_node --ros-args -p fidelity:=twin --whatever-ros-takes
softarm-bag features runs/bag --step 1.0 && python benchmarks/bench_twin.py --made-up
bash scripts/run_main.sh --targets 8 --nonsense
ros2 launch softarm_bringup softarm_sim.launch.py fidelity:=twin bogus:=1
```
"""


def test_a_made_up_flag_fails() -> None:
    quotes = quotes_in(SYNTHETIC, "synthetic.md")
    assert {q.command for q in quotes} == {
        "softarm-experiment",
        "ros2 run softarm_sim sim_node",
        "softarm-bag features",
        "benchmarks/bench_twin.py",
        "scripts/run_main.sh",
        "ros2 launch softarm_bringup softarm_sim.launch.py",
    }
    assert problems(quotes) == [
        "synthetic.md:5: `softarm-experiment` has no option --no-such-flag",
        "synthetic.md:8: `benchmarks/bench_twin.py` has no option --made-up",
        "synthetic.md:9: `scripts/run_main.sh` has no option --nonsense",
        "synthetic.md:10: softarm_sim.launch.py declares no launch argument bogus",
    ]


def test_a_made_up_command_fails() -> None:
    text = "```\nsoftarm-nothing --x\nros2 run softarm_sim no_node\npython benchmarks/bench_nothing.py\n```\n"
    assert problems(quotes_in(text, "synthetic.md")) == [
        "synthetic.md:2: no setup.py declares `softarm-nothing`",
        "synthetic.md:3: softarm_sim/setup.py declares no `no_node`",
        "synthetic.md:4: no file benchmarks/bench_nothing.py",
    ]


if __name__ == "__main__":  # the child process of options_of: one JSON line of every target's options
    captured = {t: capture(t) for t in list(sys.argv[1:])}
    print(json.dumps(captured))
