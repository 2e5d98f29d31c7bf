"""A griffe extension for the API reference: the docstrings are written for the terminal
(reStructuredText-ish), so doctest examples become fenced ``pycon`` blocks (Markdown would read
``>>>`` as nested quotes) and a literal block's ``::`` marker becomes ``:`` (the indented block
under it is already Markdown's code block). Loaded by mkdocs.yml; it changes nothing in the
package."""

import griffe


def fence_doctests(text: str) -> str:
    lines, out, i = text.splitlines(), [], 0
    while i < len(lines):
        line = lines[i]
        if line.lstrip().startswith(">>>"):
            indent = line[: len(line) - len(line.lstrip())]
            block = []
            while i < len(lines) and lines[i].strip() and lines[i].startswith(indent):
                block.append(lines[i][len(indent):])
                i += 1
            out += [indent + "```pycon"] + [indent + b for b in block] + [indent + "```"]
            continue
        stripped = line.rstrip()
        if stripped.endswith("::") and not stripped.endswith(":::"):
            line = stripped[:-1] if stripped.strip() != "::" else ""
        out.append(line)
        i += 1
    return "\n".join(out)


def _walk(obj, seen: set) -> None:
    if obj.is_alias or id(obj) in seen:
        return
    seen.add(id(obj))
    if obj.docstring is not None and "```pycon" not in obj.docstring.value:
        obj.docstring.value = fence_doctests(obj.docstring.value)
    for member in obj.members.values():
        _walk(member, seen)


class DoctestFences(griffe.Extension):
    """Rewrites every docstring of a package once it is loaded (the package's own included)."""

    def on_package(self, *, pkg, **kwargs):
        _walk(pkg, set())
