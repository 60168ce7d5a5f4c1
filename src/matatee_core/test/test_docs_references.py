"""The documents the repository cites are in the repository (issue 15).

Every file git tracks is scanned for
- a path outside the repository: the old shared notes and absolute /work paths (FORBIDDEN),
  and relative paths whose leading parent steps climb above the repository root;
- a docs page that does not exist: a bare `docs/<page>.md` resolves to the root docs/ or to the
  docs/ of a directory above the citing file (a package's own docs, e.g. matatee_drivers/docs/),
  a longer path to that path from the root or from the citing file;
- an anchor (`docs/<page>.md#<anchor>`) or an erratum (`docs/paper-errata.md E<n>`) that the
  page does not define (a heading's GitHub anchor or an explicit `<a id="...">`).
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]

# Written in pieces so that this file does not cite them itself.
FORBIDDEN = (
    '..' + '/shared',
    '/' + 'work/',
    'PAPER' + '-NOTES',
    'DESIGN' + '.md',
    'ROS2' + '-ON-PYPI',
    'UR-' + 'RTDE-NOTES',
)

_PATH_CHARS = r'A-Za-z0-9_.\-'
DOC_REF = re.compile(
    rf'(?<![{_PATH_CHARS}/])((?:[{_PATH_CHARS}]+/)*docs/[{_PATH_CHARS}]+\.md)'
    rf'(?:#([A-Za-z0-9_\-]+))?'
)
ERRATUM_REF = re.compile(r'docs/paper-errata\.md[ \t]+(E\d+)\b')
PARENT_REF = re.compile(rf'(?<![{_PATH_CHARS}/])((?:\.\./)+)(?=[{_PATH_CHARS}*])')
HEADING = re.compile(r'^#{1,6}[ \t]+(.+?)[ \t#]*$', re.M)
EXPLICIT_ID = re.compile(r'<a\s+(?:name|id)="([^"]+)"')


def github_anchor(heading: str) -> str:
    """The anchor GitHub gives a Markdown heading: lower case, punctuation dropped (hyphens and
    underscores kept), spaces to hyphens."""
    text = re.sub(r'`|\*\*?|__', '', heading).strip().lower()
    text = re.sub(r'[^\w\- ]', '', text)
    return text.replace(' ', '-')


def anchors(page: Path) -> set[str]:
    text = page.read_text(encoding='utf-8')
    return {github_anchor(h) for h in HEADING.findall(text)} | set(EXPLICIT_ID.findall(text))


def resolve_doc(ref: str, source: Path, root: Path) -> Path | None:
    """The file a docs citation in `source` (relative to `root`) names, or None."""
    if ref.startswith('docs/'):
        candidates = [root / ref] + [
            d / ref for d in (root / source).parents if d != root and root in d.parents
        ]
    else:
        candidates = [root / ref, (root / source).parent / ref]
    return next((c for c in candidates if c.is_file()), None)


def problems_in(text: str, source: Path, root: Path = ROOT) -> list[str]:
    """Every bad reference in one file's text, as 'path:line: what'."""
    out = []

    def where(pos):
        return f'{source}:{text.count(chr(10), 0, pos) + 1}'

    for bad in FORBIDDEN:
        for m in re.finditer(re.escape(bad), text):
            out.append(f'{where(m.start())}: refers outside the repository ({bad!r})')
    for m in PARENT_REF.finditer(text):
        target = ((root / source).parent / m.group(1)).resolve()
        if target != root.resolve() and root.resolve() not in target.parents:
            out.append(f'{where(m.start())}: {m.group(1)!r} climbs above the repository root')
    for m in DOC_REF.finditer(text):
        ref, anchor = m.group(1), m.group(2)
        page = resolve_doc(ref, source, root)
        if page is None:
            out.append(f'{where(m.start())}: cites {ref}, which does not exist')
        elif anchor and anchor not in anchors(page):
            out.append(f'{where(m.start())}: cites {ref}#{anchor}, which {ref} does not define')
    errata = root / 'docs' / 'paper-errata.md'
    for m in ERRATUM_REF.finditer(text):
        if not errata.is_file() or m.group(1).lower() not in anchors(errata):
            out.append(
                f'{where(m.start())}: cites docs/paper-errata.md {m.group(1)}, which it does not '
                'define'
            )
    return out


def tracked_files(root: Path) -> list[Path]:
    if shutil.which('git') is None:
        pytest.skip('git is not installed: cannot list the tracked files')
    run = subprocess.run(['git', 'ls-files', '-z'], cwd=root, capture_output=True, check=False)
    assert run.returncode == 0, (
        f'git ls-files failed in {root}: {run.stderr.decode(errors="replace")}'
    )
    return [Path(p) for p in run.stdout.decode().split('\0') if p]


def test_no_tracked_file_cites_outside_the_repository_or_a_missing_doc():
    files = tracked_files(ROOT)
    assert Path('docs/README.md') in files
    found = []
    for rel in files:
        path = ROOT / rel
        if not path.is_file():
            continue  # deleted in the work tree, not yet committed
        data = path.read_bytes()
        if b'\0' in data:
            continue  # binary
        found += problems_in(data.decode('utf-8', errors='replace'), rel)
    assert not found, 'bad references:\n' + '\n'.join(found)


def test_docs_index_lists_every_page():
    index = (ROOT / 'docs' / 'README.md').read_text(encoding='utf-8')
    pages = sorted(p.name for p in (ROOT / 'docs').glob('*.md') if p.name != 'README.md')
    assert pages, 'docs/ has no pages'
    missing = [p for p in pages if f'({p})' not in index]
    assert not missing, f'docs/README.md does not list {missing}'


@pytest.mark.parametrize(
    'text, words',
    [
        ('see ' + '..' + '/shared/notes.md', 'outside the repository'),
        ('see /' + 'work/shared/notes.md', 'outside the repository'),
        ('PAPER' + '-NOTES item 3', 'outside the repository'),
        ('(' + 'DESIGN' + '.md)', 'outside the repository'),
        ('docs/' + 'no-such-page.md', 'does not exist'),
        ('docs/design.md' + '#no-such-section', 'does not define'),
        ('docs/paper-errata.md' + ' E99', 'does not define'),
        ('path ' + '../' * 5 + 'elsewhere.txt', 'climbs above'),
    ],
)
def test_a_bad_reference_is_caught(text, words):
    found = problems_in(text, Path('src/matatee_core/matatee_core/example.py'))
    assert len(found) == 1 and words in found[0], found


@pytest.mark.parametrize(
    'text',
    [
        'docs/design.md#topics',
        'docs/paper-errata.md E1',
        'docs/paper-errata.md#e8',
        'docs/ros2-on-pypi.md#trap-3',
        'matatee_drivers/docs/protocol.md',
        'centreline: ' + '../' + 'esophagus_centreline.csv',
    ],
)
def test_a_good_reference_passes(text):
    assert problems_in(text, Path('config/scenarios/example.yaml')) == []


def test_package_docs_resolve_from_inside_the_package():
    source = Path('matatee_drivers/matatee_drivers/wire_imu.py')
    cite = 'docs/' + 'protocol.md'  # matatee_drivers/docs/, not the root docs/
    assert problems_in(f'({cite}, "IMU frame")', source) == []
    assert problems_in(f'({cite})', Path('README.md')) != []
