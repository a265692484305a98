"""The README's and docs' relative links lead somewhere: the file exists and so does the anchor."""

from __future__ import annotations

import re
from collections import Counter
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"\]\(([^)\s]+)\)")


def anchors(text: str) -> set[str]:
    """The anchors GitHub makes for a page: its ``<a id>``s and heading slugs (lower case,
    punctuation but hyphens dropped, spaces to hyphens, repeats numbered -1, -2, ...)."""
    found = set(re.findall(r'<a id="([^"]+)"', text))
    seen: Counter[str] = Counter()
    body = re.sub(r"^```.*?^```", "", text, flags=re.M | re.S)  # no headings in code blocks
    for heading in re.findall(r"^#{1,6} (.+)$", body, flags=re.M):
        slug = re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")
        found.add(slug if not seen[slug] else f"{slug}-{seen[slug]}")
        seen[slug] += 1
    return found


def broken_links(page: Path) -> list[str]:
    broken = []
    for target in LINK.findall(page.read_text()):
        if re.match(r"[a-z]+:", target):  # http:, https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        linked = (page.parent / path).resolve() if path else page
        if not linked.exists():
            broken.append(f"{target} (no such file)")
        elif anchor and linked.suffix == ".md" and anchor not in anchors(linked.read_text()):
            broken.append(f"{target} (no such anchor)")
    return broken


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_relative_links_resolve(page):
    assert not broken_links(page), f"{page.name}: {broken_links(page)}"


def test_the_checker_sees_a_broken_anchor_and_file(tmp_path):
    page = tmp_path / "p.md"
    page.write_text(
        '## Results on X-v0\n## Results on X-v0\n<a id="kept"></a>\n'
        "[a](#results-on-x-v0) [b](#results-on-x-v0-1) [c](#kept) [d](#gone) [e](nowhere.md)"
        " [f](https://example.org/#x)\n"
    )
    assert broken_links(page) == ["#gone (no such anchor)", "nowhere.md (no such file)"]


def test_the_layout_names_every_module_and_example():
    """The README's Layout section is where a newcomer finds a module's job: a module added
    without a line there is hard to find."""
    readme = (ROOT / "README.md").read_text()
    layout = readme[readme.index("## Layout") :]
    layout = layout[: layout.index("\n## ", 1)]
    modules = [
        path
        for package in ("contact_gym", "perception", "policies", "examples")
        for path in sorted((ROOT / package).rglob("*.py"))
        if path.name != "__init__.py"
    ]
    assert len(modules) > 40  # the packages were found
    unnamed = [
        str(p.relative_to(ROOT))
        for p in modules
        if not re.search(rf"[`/]{re.escape(p.name)}`", layout)  # `name.py` or `package/name.py`
    ]
    assert not unnamed, f"README Layout does not name {unnamed}"
