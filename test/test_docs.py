"""The docs are self-contained: every relative link resolves to a file of the repository."""

from __future__ import annotations

import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PAGES = sorted([ROOT / 'README.md', *(ROOT / 'doc').glob('*.md')])
LINK = re.compile(r'\]\(([^)\s]+)(?:\s+"[^"]*")?\)')


def links(text: str) -> list[str]:
    """Targets of the Markdown links and images in ``text``, outside code spans."""
    text = re.sub(r'```.*?```', '', text, flags=re.S)
    text = re.sub(r'`[^`\n]*`', '', text)
    return LINK.findall(text)


def broken(page: pathlib.Path, root: pathlib.Path = ROOT) -> list[str]:
    """Links of ``page`` that leave ``root`` or point at a missing file."""
    out = []
    for target in links(page.read_text(encoding='utf-8')):
        if re.match(r'[a-z]+://', target) or target.startswith(('mailto:', '#')):
            continue
        path = target.split('#', 1)[0]
        resolved = (page.parent / path).resolve()
        if root.resolve() not in (resolved, *resolved.parents):
            out.append(f'{page.name}: {target} leaves the repository')
        elif not resolved.exists():
            out.append(f'{page.name}: {target} does not exist')
    return out


def test_there_are_pages():
    assert len(PAGES) > 5 and (ROOT / 'doc' / 'model.md') in PAGES


@pytest.mark.parametrize('page', PAGES, ids=[p.name for p in PAGES])
def test_every_link_stays_in_the_repository_and_resolves(page):
    assert broken(page) == []


def test_the_checker_catches_a_link_out_and_a_missing_file(tmp_path):
    (tmp_path / 'doc').mkdir()
    (tmp_path / 'doc' / 'a.md').write_text('x')
    page = tmp_path / 'doc' / 'p.md'
    page.write_text(
        '[ok](a.md) [web](https://example.org/x) [anchor](#here) '
        '[out](../../shared/MODEL.md) [gone](b.md#s) `[code](nowhere.md)`\n'
        '```\n[block](nowhere.md)\n```\n![fig](a.md)'
    )
    assert broken(page, tmp_path) == [
        'p.md: ../../shared/MODEL.md leaves the repository',
        'p.md: b.md#s does not exist',
    ]
