"""The size conventions of docs/developing.md: no Python file in drwkv/ over 500 lines, and no function over
80 lines, in Python (drwkv/, envs/, setup.py) or in C++ (csrc/, found by counting braces)."""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MAX_FILE_LINES = 500
MAX_FUNCTION_LINES = 80


def python_files(*folders: str) -> list[Path]:
    return sorted(p for folder in folders for p in (ROOT / folder).rglob("*.py"))


def python_functions(path: Path):
    """(name, first line, lines) of every function and method, decorators included."""
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            first = min([node.lineno] + [d.lineno for d in node.decorator_list])
            yield node.name, first, node.end_lineno - first + 1


def code_only(text: str) -> str:
    """C++ text with comments, string and character literals and preprocessor lines blanked out (newlines
    kept, so that offsets still give line numbers)."""
    out, i, n = [], 0, len(text)
    while i < n:
        if text.startswith("//", i) or (text[i] == "#" and text[text.rfind("\n", 0, i) + 1 : i].strip() == ""):
            end = text.find("\n", i)
            end = n if end < 0 else end
        elif text.startswith("/*", i):
            end = text.index("*/", i) + 2
        elif text[i] == '"' or (text[i] == "'" and not text[i - 1].isalnum()):  # not a digit separator
            end = i + 1
            while text[end] != text[i]:
                end += 2 if text[end] == "\\" else 1
            end += 1
        else:
            out.append(text[i])
            i += 1
            continue
        out.append(re.sub(r"[^\n]", " ", text[i:end]))
        i = end
    return "".join(out)


CONTAINER = re.compile(r"(namespace|struct|class|union|enum)\b")


def without_template_head(head: str) -> str:
    """`head` without its leading `template <...>` parameter lists (a `<` or `>` in parentheses, such as
    a shift in a default value, does not count)."""
    head = head.lstrip()
    while head.startswith("template"):
        angles, parens, i = 0, 0, head.index("<")
        while True:
            parens += {"(": 1, ")": -1}.get(head[i], 0)
            if not parens:
                angles += {"<": 1, ">": -1}.get(head[i], 0)
                if angles == 0:
                    break
            i += 1
        head = head[i + 1 :].lstrip()
    return head


def cpp_functions(path: Path):
    """(name, first line, lines) of every function outside another function: a `{` outside any function
    whose head (the text since the previous `;`, `{` or `}`) holds a `)`, the end of the parameter list,
    and does not open a namespace, struct, class, union or enum. Lambdas and blocks count with their
    function, which starts at its head's first line (its template line)."""
    code = code_only(path.read_text())
    open_blocks = []  # per open brace: the start of the function it opens, or None
    depth_in_function = 0
    head_start = 0
    for match in re.finditer(r"[{};]", code):
        at = match.start()
        if match.group() == ";":
            head_start = at + 1
            continue
        if match.group() == "{":
            head = code[head_start:at]
            opens_function = (depth_in_function == 0 and ")" in head
                              and not CONTAINER.match(without_template_head(head)))
            if depth_in_function or opens_function:
                depth_in_function += 1
            open_blocks.append(head_start + len(head) - len(head.lstrip()) if opens_function else None)
        else:
            start = open_blocks.pop()
            if depth_in_function:
                depth_in_function -= 1
            if start is not None:
                first = code.count("\n", 0, start) + 1
                names = re.findall(r"([\w:~]+)\s*\(", code[start : code.index("{", start)])
                yield (names[0] if names else "?"), first, code.count("\n", 0, at) + 2 - first
        head_start = at + 1


def over(limit, items):
    return [f"{where}:{first} {name} ({lines} lines)" for where, (name, first, lines) in items if lines > limit]


def test_no_python_file_in_the_package_is_over_500_lines():
    long_files = [f"{p.relative_to(ROOT)} ({n} lines)" for p in python_files("drwkv")
                  if (n := len(p.read_text().splitlines())) > MAX_FILE_LINES]
    assert not long_files, f"over {MAX_FILE_LINES} lines: {long_files}"


def test_no_python_function_is_over_80_lines():
    paths = python_files("drwkv", "envs") + [ROOT / "setup.py"]
    functions = [(p.relative_to(ROOT), f) for p in paths for f in python_functions(p)]
    assert not over(MAX_FUNCTION_LINES, functions)


def test_no_cpp_function_is_over_80_lines():
    paths = sorted(p for p in (ROOT / "csrc").rglob("*") if p.suffix in (".cpp", ".h"))
    functions = [(p.relative_to(ROOT), f) for p in paths for f in cpp_functions(p)]
    assert not over(MAX_FUNCTION_LINES, functions)


@pytest.mark.parametrize("source, expected", [
    ("int f(int a) {\n  return a;\n}\n", [("f", 1, 3)]),
    ("namespace n {\ntemplate <int N>\nstruct S {\n  int g() const { return N; }\n};\n}\n", [("g", 4, 1)]),
    ("void h() {\n  auto l = [](int x) { return x; };\n  // } a brace in a comment\n  const char* s = \"{\";\n}\n",
     [("h", 1, 5)]),
    ("int table[] = {1, 2};\nvoid k();\n", []),
    ("template <class T, int N = (1 << 2)>\nT m(T x) {\n  return x;\n}\nstruct alignas(64) A {\n};\n", [("m", 1, 4)]),
])
def test_the_cpp_brace_count_finds_function_bodies(tmp_path, source, expected):
    path = tmp_path / "example.cpp"
    path.write_text(source)
    assert list(cpp_functions(path)) == expected
