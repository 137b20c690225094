"""The README and the manuals render as meant and name only what exists.

Each hand-written Markdown file (README.md, docs/*.md) is parsed with markdown-it-py (CommonMark,
as GitHub renders it, plus tables) and checked:

- every code block is a code block: no command or Python line (``hevtwin …``, ``python -m …``,
  ``from twin …``) renders as prose, and no paragraph hides an indented block (a line indented
  four columns past the paragraph's first, which CommonMark folds into the paragraph);
- every ``hevtwin X --opt`` (code blocks and inline code) names a subcommand of
  ``twin.workflows.cli.build_parser()`` and options of that subcommand, every ``--set key=value``
  is a key and value a scenario accepts, every ``python -m MODULE --opt`` / ``python SCRIPT.py``
  names a module or script of the repository whose source declares the option;
- every Python block is fenced as ``python`` (a block that begins with an import must be) and compiles;
- every relative link and image points at an existing file, and an anchor at a heading of it;
- every repository path named (``twin/…``, ``scenarios/…``, ``docs/…``, …) exists, and every
  dotted name (``twin.simulate.Simulation``) is a module of the repository and a name it defines;
- the README has one row in its command table and one example for every subcommand.

The generated reports (docs/study/, docs/sensitivity/, docs/optimize*/, docs/calibration.md) are
written by their commands; only their links are checked here.
"""
from __future__ import annotations

import ast
import re
import shlex
import unicodedata
from functools import cache
from pathlib import Path

import pytest
from markdown_it import MarkdownIt

ROOT = Path(__file__).resolve().parents[2]
GENERATED_DIRS = ("docs/study", "docs/sensitivity", "docs/optimize", "docs/optimize_damping")
GENERATED_FILES = ("docs/calibration.md",)        # hevtwin calibrate writes it


def hand_written() -> list[Path]:
    return [ROOT / "README.md"] + sorted(p for p in (ROOT / "docs").glob("*.md")
                                         if p.relative_to(ROOT).as_posix() not in GENERATED_FILES)


def generated() -> list[Path]:
    out = [ROOT / f for f in GENERATED_FILES]
    for d in GENERATED_DIRS:
        out += sorted((ROOT / d).rglob("*.md"))
    return out


def rel(path: Path) -> str:
    return path.relative_to(ROOT).as_posix() if path.is_relative_to(ROOT) else path.name


@cache
def tokens(path: Path):
    return MarkdownIt("commonmark").enable("table").parse(path.read_text())


def walk(toks):
    """Every token, inline children included."""
    for t in toks:
        yield t
        yield from t.children or ()


def code_blocks(path: Path):
    """(line, info, text) of every fenced and indented block."""
    for t in tokens(path):
        if t.type in ("fence", "code_block"):
            yield t.map[0] + 1, (t.info.strip() if t.type == "fence" else ""), t.content


def inline_code(path: Path):
    """(line, text) of every inline code span."""
    for t in tokens(path):
        if t.type == "inline":
            for c in t.children or ():
                if c.type == "code_inline":
                    yield t.map[0] + 1, c.content


def prose(path: Path):
    """(line, text) of every inline run (paragraphs, list items, headings, table cells) with the
    inline code left out."""
    for t in tokens(path):
        if t.type == "inline":
            text = "".join(c.content if c.type == "text" else "\n" if c.type in ("softbreak", "hardbreak")
                           else " " for c in t.children or ())
            yield t.map[0] + 1, text


# ---------------------------------------------------------------------------------------------
# code blocks that render as prose

#: a line of prose that begins like this was meant as code
CODE_STARTS = re.compile(r"^\s*(hevtwin\s+(run|study|sensitivity|optimize|modes|calibrate|validate|tune|fmu|compare)\b|python3?\s+(-m\s+)?[\w./]|from\s+(twin|bodies|controllers)[\w.]*\s+import"
                         r"|import\s+(twin|bodies|controllers|numpy|fmpy)\b|pip\s+install|PYTHONPATH=|\$\s)")


def _text_column(line: str) -> int:
    """Where a source line's text starts, past its indentation and a list marker or quote."""
    m = re.match(r"^(\s*(?:[-*+]\s+|\d+[.)]\s+|>\s*)?)", line)
    return len(m.group(1).expandtabs(4))


def prose_code(path: Path) -> list[str]:
    bad = []
    lines = path.read_text().splitlines()
    for t in tokens(path):
        if t.type == "inline":
            for i, text in enumerate(t.content.splitlines()):
                if CODE_STARTS.match(text):
                    bad.append(f"{rel(path)}:{t.map[0] + 1 + i}: code as prose: {text.strip()[:70]!r}")
        if t.type == "paragraph_open":
            first, last = t.map
            base = _text_column(lines[first])
            for n in range(first + 1, last):
                line = lines[n]
                if line.strip() and len(line) - len(line.lstrip()) >= base + 4:
                    bad.append(f"{rel(path)}:{n + 1}: an indented line inside a paragraph (a code block needs "
                               f"a blank line before it): {line.strip()[:60]!r}")
                    break
    return bad


@pytest.mark.parametrize("path", hand_written(), ids=rel)
def test_every_code_block_is_a_code_block(path):
    assert prose_code(path) == []


def test_the_prose_check_catches_the_known_defects(tmp_path):
    """The ways a block turned into prose: a paragraph line before it without a blank line, a
    first line left unindented, a synopsis left unindented."""
    cases = ("Run it:\n    hevtwin run scenarios/baseline.toml\n",
             "## Scripting\n\nfrom twin import api\n    sc = api.load_scenario('x')\n",
             "# T\n\nhevtwin validate [--quick]\n\nprints a table.\n")
    for k, text in enumerate(cases):
        p = tmp_path / f"case{k}.md"
        p.write_text(text)
        assert prose_code(p), text


# ---------------------------------------------------------------------------------------------
# commands and options

@cache
def subparsers() -> dict:
    from twin.workflows.cli import build_parser
    ap = build_parser()
    action = next(a for a in ap._actions if a.__class__.__name__ == "_SubParsersAction")
    return action.choices


def shell_commands(text: str):
    """The commands of a shell block or span: continuation lines (``\\``, or an indented line of
    options under a synopsis) joined, comments and prompts dropped, split at ``&&``, ``;``, ``|`` and ``&``."""
    text = re.sub(r"\\\n\s*", " ", text)
    text = re.sub(r"\n\s+(?=\[?--)", " ", text)          # a synopsis's option lines continue its command
    for line in text.splitlines():
        line = re.sub(r"^\s*\$\s+", "", line)
        line = re.sub(r"(^|\s)#.*$", "", line)
        for part in re.split(r"\s*(?:&&|;|\s\|\|?\s|\s&(?=\s|$))\s*", line):
            if part.strip():
                yield part.strip()


OPTION = re.compile(r"(?<![\w-])(--?[A-Za-z][\w-]*)")
PLACEHOLDER = re.compile(r"^(key|KEY)$|[<>…]|^[A-Z_]+$")


def _words(cmd: str) -> list[str]:
    try:
        return shlex.split(cmd)
    except ValueError:
        return cmd.split()


@cache
def baseline_scenario():
    from twin.scenario import Scenario
    return Scenario.from_file(ROOT / "scenarios" / "baseline.toml")


def check_hevtwin(cmd: str) -> list[str]:
    words = _words(cmd)
    if len(words) < 2 or not re.fullmatch(r"[a-z]+", words[1]):
        return []                                       # "hevtwin" alone, or a word in prose
    sub = subparsers().get(words[1])
    if sub is None:
        return [f"no subcommand {words[1]!r} ({cmd[:60]})"]
    known = set(sub._option_string_actions)
    bad = [f"hevtwin {words[1]} has no option {o}" for o in OPTION.findall(" ".join(words[2:]))
           if o.startswith("--") and o not in known]
    for m in re.finditer(r"--set[ =]([\w.\"]+)=(\S+)", cmd):
        key, value = m.group(1).strip('"'), m.group(2).rstrip("]")
        if PLACEHOLDER.search(key) or PLACEHOLDER.search(value):
            continue
        from twin.scenario import parse_override
        try:
            k, v = parse_override(f"{key}={value}")
            baseline_scenario().with_overrides({k: v})
        except Exception as exc:                        # noqa: BLE001 - the message is the finding
            bad.append(f"--set {key}={value}: {type(exc).__name__}: {exc}")
    return bad


def _module_file(module: str) -> Path | None:
    base = ROOT.joinpath(*module.split("."))
    for p in (base.with_suffix(".py"), base / "__main__.py", base / "__init__.py"):
        if p.is_file():
            return p
    return None


def check_python(cmd: str) -> list[str]:
    words = _words(cmd)
    words = [w for w in words if not re.fullmatch(r"[A-Z_]+=\S*", w)]        # PYTHONPATH=... python
    if not words or not re.fullmatch(r"python3?", words[0]) or len(words) < 2:
        return []
    if words[1] == "-m":
        module = words[2] if len(words) > 2 else ""
        if "*" in module:
            return []                                   # a family of modules: twin.workflows.figures.*
        if not module.startswith(("twin", "bodies", "controllers", "benchmarks")):
            return []                                   # pytest, pip, … : not the project's
        src = _module_file(module)
        if src is None:
            return [f"python -m {module}: no such module in the repository"]
        rest = words[3:]
    elif words[1].endswith(".py"):
        src = ROOT / words[1]
        if not src.is_file():
            return [f"python {words[1]}: no such script"]
        rest = words[2:]
    else:
        return []
    code = src.read_text()
    if src.name == "__main__.py" or "argparse" not in code:
        code += "".join(p.read_text() for p in src.parent.glob("*.py"))
    return [f"{src.relative_to(ROOT)} declares no option {o}" for o in OPTION.findall(" ".join(rest))
            if o.startswith("--") and f'"{o}"' not in code and f"'{o}'" not in code]


def commands(path: Path):
    """(line, command) of every shell command in the code blocks and inline code spans."""
    for line, info, text in code_blocks(path):
        if info in ("", "sh", "bash", "shell", "console"):
            for cmd in shell_commands(text):
                yield line, cmd
    for line, text in inline_code(path):
        if re.match(r"^(hevtwin\s|python3?\s)", text):
            for cmd in shell_commands(text):
                yield line, cmd


@pytest.mark.parametrize("path", hand_written(), ids=rel)
def test_commands_name_existing_subcommands_and_options(path):
    bad = []
    for line, cmd in commands(path):
        found = check_hevtwin(cmd) if cmd.startswith("hevtwin ") else check_python(cmd)
        bad += [f"{rel(path)}:{line}: {b}" for b in found]
    assert bad == []


def test_the_command_check_catches_a_wrong_option():
    assert check_hevtwin("hevtwin run scenarios/baseline.toml --no-such-option")
    assert check_hevtwin("hevtwin runn scenarios/baseline.toml")
    assert check_hevtwin("hevtwin run scenarios/baseline.toml --set engine.no_such_key=1")
    assert check_python("python -m twin.workflows.calibrate.structure --no-such-option")
    assert not check_hevtwin("hevtwin validate --quick")
    assert not check_hevtwin("hevtwin run SCENARIO [--set key=value]... [--out DIR] [--force]")


def test_the_readme_shows_every_command():
    """A row of the command table and one example for every subcommand."""
    readme = ROOT / "README.md"
    cells = [line for _, line in inline_code(readme)]
    examples = {cmd.split()[1] for _, info, text in code_blocks(readme)
                for cmd in shell_commands(text) if cmd.startswith("hevtwin ")}
    missing = [f"{name}: {what}" for name in subparsers()
               for what, ok in (("table row", any(c.startswith(f"hevtwin {name}") for c in cells)),
                                ("example", name in examples)) if not ok]
    assert missing == []


# ---------------------------------------------------------------------------------------------
# Python blocks

PYTHON_START = re.compile(r"^(from\s+[\w.]+\s+import\s|import\s+\w)")


def python_blocks(path: Path):
    """(line, text) of the blocks fenced as ``python``: the ones a reader may run."""
    for line, info, text in code_blocks(path):
        if info.split()[:1] in (["python"], ["py"]):
            yield line, text


@pytest.mark.parametrize("path", hand_written(), ids=rel)
def test_python_blocks_compile(path):
    bad = []
    for line, text in python_blocks(path):
        try:
            compile(text, f"{rel(path)}:{line}", "exec")
        except SyntaxError as exc:
            bad.append(f"{rel(path)}:{line + (exc.lineno or 1)}: {exc.msg}")
    assert bad == []


@pytest.mark.parametrize("path", hand_written(), ids=rel)
def test_python_is_fenced_as_python(path):
    """A block that begins with an import is Python: fenced as ``python``, so it is highlighted and
    compiled above."""
    bad = [f"{rel(path)}:{line}: fence it as ```python" for line, info, text in code_blocks(path)
           if info.split()[:1] not in (["python"], ["py"]) and PYTHON_START.match(text.lstrip())]
    assert bad == []


# ---------------------------------------------------------------------------------------------
# links, images, anchors

def slug(text: str) -> str:
    """GitHub's heading anchor: lower case, punctuation dropped, spaces to hyphens."""
    keep = "".join(c for c in text.lower()
                   if c in " -_" or unicodedata.category(c)[0] in "LM" or unicodedata.category(c) == "Nd")
    return keep.replace(" ", "-")


@cache
def anchors(path: Path) -> set[str]:
    toks, out, seen = tokens(path), set(), {}
    for i, t in enumerate(toks):
        if t.type == "heading_open":
            text = "".join(c.content for c in toks[i + 1].children or () if c.type in ("text", "code_inline"))
            s = slug(text)
            n = seen.get(s, 0)
            seen[s] = n + 1
            out.add(s if n == 0 else f"{s}-{n}")
    return out


def links(path: Path):
    """(line, target) of every link and image."""
    for t in tokens(path):
        if t.type == "inline":
            for c in t.children or ():
                if c.type == "link_open":
                    yield t.map[0] + 1, c.attrs.get("href", "")
                elif c.type == "image":
                    yield t.map[0] + 1, c.attrs.get("src", "")


def broken_links(path: Path) -> list[str]:
    bad = []
    for line, target in links(path):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):                  # https:, mailto:
            continue
        file_part, _, anchor = target.partition("#")
        dest = (path.parent / file_part).resolve() if file_part else path
        where = f"{rel(path)}:{line}: {target}"
        if not dest.exists():
            bad.append(f"{where}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            bad.append(f"{where}: no heading #{anchor} in {dest.relative_to(ROOT)}")
    return bad


@pytest.mark.parametrize("path", hand_written() + generated(), ids=rel)
def test_links_and_images_resolve(path):
    assert broken_links(path) == []


# ---------------------------------------------------------------------------------------------
# file paths and dotted names

PATH = re.compile(r"(?<![\w./-])((?:twin|bodies|controllers|scenarios|tests|benchmarks|docs)/[\w./-]*[\w/])")
#: named paths that are not files of the repository: what a command or test writes
WRITTEN = ("tests/artifacts/",                  # the browser test's screenshots
           "docs/validity")                     # an example --out folder


def named_paths(path: Path):
    """(line, path) of every repository path in the prose, inline code and shell commands (the
    folder an ``--out``, ``--write-back`` or ``--storage`` writes left out)."""
    for line, text in list(prose(path)) + list(inline_code(path)):
        for m in PATH.finditer(text):
            yield line, m.group(1)
    for line, cmd in commands(path):
        cmd = re.sub(r"--(out|write-back|storage)[ =]\S+", "", cmd)
        for m in PATH.finditer(cmd):
            yield line, m.group(1)


def missing_path(p: str, doc: Path) -> bool:
    if re.search(r"[<>*{}…]|/[A-Z]+(/|$)|\.\.\.", p) or p.startswith(WRITTEN):
        return False
    p = p.rstrip(".")
    return not ((ROOT / p).exists() or (doc.parent / p).exists())


@pytest.mark.parametrize("path", hand_written(), ids=rel)
def test_named_paths_exist(path):
    bad = sorted({f"{rel(path)}:{line}: {p}" for line, p in named_paths(path) if missing_path(p, path)})
    assert bad == []


@cache
def defined_names(src: Path) -> set[str]:
    tree = ast.parse(src.read_text())
    out = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            out.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            for tgt in (node.targets if isinstance(node, ast.Assign) else [node.target]):
                out.update(n.id for n in ast.walk(tgt) if isinstance(n, ast.Name))
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            out.update((a.asname or a.name).split(".")[0] for a in node.names)
    if src.name == "__init__.py":
        out.update(p.stem for p in src.parent.glob("*.py"))
        out.update(p.name for p in src.parent.iterdir() if (p / "__init__.py").is_file())
    return out


DOTTED = re.compile(r"^((?:twin|bodies|controllers)(?:\.\w+)+)(?::(\w+))?")


def missing_name(ref: str) -> str | None:
    m = DOTTED.match(ref)
    parts = m.group(1).split(".") + ([m.group(2)] if m.group(2) else [])
    for n in range(len(parts), 0, -1):
        src = _module_file(".".join(parts[:n]))
        if src is not None:
            break
    else:
        return f"{ref}: no such module"
    attr = parts[n:n + 1]
    if attr and attr[0] not in defined_names(src):
        return f"{ref}: {src.relative_to(ROOT)} defines no {attr[0]}"
    return None


@pytest.mark.parametrize("path", hand_written(), ids=rel)
def test_dotted_names_exist(path):
    bad = []
    for line, text in inline_code(path):
        if DOTTED.match(text):
            found = missing_name(text)
            if found:
                bad.append(f"{rel(path)}:{line}: {found}")
    assert bad == []
