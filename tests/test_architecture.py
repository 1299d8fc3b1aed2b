"""The project's imports run one way: no cycle among its modules, and a core without RL.

Every ``import`` statement of ``marketsim`` and ``agents`` is read from the source (at module
level and inside functions alike, since a function-level import closes a cycle as surely
when it runs), resolved to the project's modules, and the graph checked.
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("marketsim", "agents")
# What the world may import besides the standard library and itself (numba: the matcher's
# compiled loop, docs/performance.md).
CORE_ALLOWED = {"numpy", "h3", "numba"}


def modules() -> dict[str, Path]:
    found = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            found[name] = path
    return found


def imported_names(name: str, path: Path) -> set[str]:
    """Dotted names the module imports (``from a import b`` gives ``a.b`` if that is a
    module of the project, else ``a``)."""
    project = modules()
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".")
                if path.name != "__init__.py":
                    base = base[:-1]
                base = base[: len(base) - node.level + 1]
                prefix = ".".join([*base, *([node.module] if node.module else [])])
            else:
                prefix = node.module or ""
            subs = [f"{prefix}.{a.name}" for a in node.names if f"{prefix}.{a.name}" in project]
            out.update(subs if len(subs) == len(node.names) else [prefix, *subs])
    return out


def project_graph() -> dict[str, set[str]]:
    project = modules()
    graph = {}
    for name, path in project.items():
        deps = set()
        for dotted in imported_names(name, path):
            while dotted and dotted not in project:
                dotted = dotted.rpartition(".")[0]
            if dotted and dotted != name:
                deps.add(dotted)
        graph[name] = deps
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_import_cycle_among_the_projects_modules():
    assert cycles(project_graph()) == []


DOC = ROOT / "docs" / "architecture.md"
ROOM_ROW = re.compile(r"^\| `(?P<path>[\w/.]+)` \| (?P<room>\d) \|")


def room_table(text: str) -> dict[str, int]:
    """The rooms of ``docs/architecture.md``'s room table, lowest first: dotted module prefix ->
    room (a row's path ``marketsim/lab/`` gives ``marketsim.lab``, ``marketsim/env.py`` gives
    ``marketsim.env``). A module may import its own room's modules and lower ones only; the
    longest matching prefix names a module's room."""
    section = text.split("### The room table", 1)[1].split("\n#", 1)[0]
    rows = [m for line in section.splitlines() if (m := ROOM_ROW.match(line))]
    return {
        m["path"].removesuffix("/").removesuffix(".py").replace("/", "."): int(m["room"])
        for m in rows
    }


ROOMS = room_table(DOC.read_text(encoding="utf-8"))


def room(name: str) -> int | None:
    """The room of a module (None for the ``marketsim`` package's facade, which lazily
    re-exports the public names of every room)."""
    matches = [p for p in ROOMS if name == p or name.startswith(p + ".")]
    return ROOMS[max(matches, key=len)] if matches else None


def test_imports_run_one_way_from_the_cli_down_to_the_world():
    upward = [
        f"{name} (room {room(name)}) imports {dep} (room {room(dep)})"
        for name, deps in project_graph().items()
        for dep in deps
        if room(name) is not None and room(dep) is not None and room(dep) > room(name)
    ]
    assert upward == []
    assert {name for name in modules() if room(name) is None} == {"marketsim"}


def test_the_room_table_is_read_from_the_doc_and_every_row_names_a_module():
    assert ROOMS["marketsim.core"] == 0 and ROOMS["agents"] == 2
    assert ROOMS["marketsim.lab"] == 3 and ROOMS["marketsim.lab.cli"] == 4
    project = modules()
    stale = [p for p in ROOMS if not any(n == p or n.startswith(p + ".") for n in project)]
    assert stale == []


def test_the_room_table_parser_reads_rows_and_ignores_prose():
    text = (
        "# A\n### The room table\n\nprose `x/` | 9 |\n| path | room |\n|---|---|\n"
        "| `marketsim/core/` | 0 | the world |\n| `marketsim/lab/cli.py` | 4 | |\n"
        "## Next\n| `agents/` | 2 | |\n"
    )
    assert room_table(text) == {"marketsim.core": 0, "marketsim.lab.cli": 4}


def doc_names(path: Path, text: str) -> bool:
    """Whether ``text`` names the module at ``path`` by its path from the repository root or
    from ``marketsim/`` (a package by its folder), not as the tail of a longer path."""
    relative = path.relative_to(ROOT)
    if relative.name == "__init__.py":
        wanted = [f"{relative.parent.as_posix()}/"]
    else:
        wanted = [relative.as_posix()]
    if wanted[0].startswith("marketsim/") and wanted[0] != "marketsim/":
        wanted.append(wanted[0].removeprefix("marketsim/"))
    return any(re.search(rf"(?<![\w/.]){re.escape(w)}(?![\w])", text) for w in wanted)


def test_the_architecture_doc_names_every_module():
    text = DOC.read_text(encoding="utf-8")
    unnamed = sorted(
        str(path.relative_to(ROOT)) for path in modules().values() if not doc_names(path, text)
    )
    assert unnamed == [], f"docs/architecture.md does not name: {unnamed}"


def test_a_module_is_named_by_its_path_not_as_the_tail_of_another():
    run = ROOT / "marketsim" / "calibration" / "run.py"
    assert doc_names(run, "the profile (`calibration/run.py`)")
    assert doc_names(run, "`marketsim/calibration/run.py`")
    assert not doc_names(run, "`lab/reports/run.py` and `run.py`")
    assert not doc_names(run, "`calibration/run.pyc`")
    assert doc_names(ROOT / "marketsim" / "lab" / "reports" / "__init__.py", "`lab/reports/`")


def test_the_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_the_core_imports_only_numpy_h3_numba_the_standard_library_and_itself():
    project = modules()
    stdlib = set(sys.stdlib_module_names)
    for name, path in project.items():
        if not name.startswith("marketsim.core"):
            continue
        for dotted in imported_names(name, path):
            top = dotted.split(".")[0]
            if top == "__future__" or top in stdlib or top in CORE_ALLOWED:
                continue
            assert dotted.startswith("marketsim.core"), f"{name} imports {dotted}"


def function_level_imports() -> list[tuple[Path, int, list[str]]]:
    """(file, line, the statement's line and the one above) of every import inside a
    function of the project."""
    found = []
    for path in modules().values():
        lines = path.read_text(encoding="utf-8").splitlines()
        for fn in ast.walk(ast.parse("\n".join(lines))):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for node in ast.walk(fn):
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    above = lines[node.lineno - 2] if node.lineno > 1 else ""
                    found.append((path, node.lineno, [lines[node.lineno - 1], above]))
    # A nested function's imports are inside its outer function's too: once each.
    return sorted({(p, n): (p, n, t) for p, n, t in found}.values())


def test_every_import_inside_a_function_says_why_it_is_there():
    """A function-level import keeps a heavy module (torch, matplotlib, ray) off a light
    path; the reason is a comment on its line, or on the comment or import line above."""

    def reasoned(line: str, above: str) -> bool:
        above = above.strip()
        return (
            "#" in line
            or above.startswith("#")
            or (above.startswith(("import ", "from ")) and "#" in above)
        )

    unexplained = [
        f"{path.relative_to(ROOT)}:{line}: {text.strip()}"
        for path, line, (text, above) in function_level_imports()
        if not reasoned(text, above)
    ]
    assert unexplained == []


def _loaded_after(code: str) -> set[str]:
    """Which of the heavy packages a fresh interpreter holds after running ``code``."""
    probe = f"{code}\nimport sys\nprint(' '.join(sorted(m for m in {HEAVY!r} if m in sys.modules)))"
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, cwd=ROOT, check=True
    )
    return set(out.stdout.split())


HEAVY = ("torch", "matplotlib", "ray", "pandas", "yaml", "pydantic")


def test_the_light_paths_stay_light():
    """What keeps a function-level import worth its place: the world loads without the
    harness, and the CLI's parser and a rule-only market without torch, matplotlib or ray."""
    # numba reads its optional config file with yaml when yaml is installed: that one is
    # numba's import, not the world's.
    world = _loaded_after("import marketsim.core.market, marketsim.env")
    assert world - _loaded_after("import numba") == set()
    cli = "import marketsim.lab.cli as c; c.build_parser()"
    assert _loaded_after(cli) & {"torch", "matplotlib", "ray"} == set()
    rules = (
        "import marketsim, agents\n"
        "env = marketsim.make_env('scenarios/threshold.yaml', horizon=2)\n"
        "a = agents.make('fixed_ratio', env=env, platform=env.possible_agents[0])"
    )
    assert _loaded_after(rules) & {"torch", "matplotlib", "ray"} == set()


def test_a_module_over_500_lines_says_why_in_its_docstring():
    long = []
    for name, path in modules().items():
        text = path.read_text(encoding="utf-8")
        docstring = ast.get_docstring(ast.parse(text)) or ""
        if len(text.splitlines()) > 500 and "Length (" not in docstring:
            long.append(name)
    assert long == []
