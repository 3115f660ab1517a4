"""The documentation site (docs/, mkdocs.yml) builds strictly, its examples run and its links resolve.

- ``mkdocs build --strict`` succeeds and renders the API reference from the docstrings;
- every ```python block of every page runs, the blocks of one page in order in one namespace, in a temp cwd;
- every fence is tagged ``python`` (run here), ``yaml`` (parsed here), ``text`` or ``bash`` (shown only), so nothing
  escapes silently;
- relative links of the pages and of the README point at files that exist and at headings that exist there;
- an example that calls a deprecated mamihoi name (a flat ``MaMiHOI`` keyword, ``known=``) fails: the docs show
  today's API;
- every ``mamihoi`` command line of a fence gives an overlay config only after its base (``config_files``).
"""

from __future__ import annotations

import importlib.util
import os
import re
import shlex
import subprocess
import sys
import unicodedata
import warnings
from contextlib import contextmanager
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
PAGES = sorted(DOCS.rglob("*.md"))
FENCE_LANGUAGES = {"python", "text", "bash", "yaml"}

_PYTHON_BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)
_FENCE = re.compile(r"^```(\S*)\n.*?^```", re.S | re.M)
_LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)|!\[[^\]]*\]\(([^)\s]+)\)")
_HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*$", re.M)


def slugify(heading: str) -> str:
    """The anchor Python-Markdown's ``toc`` extension gives a heading (its default slugify)."""
    text = unicodedata.normalize("NFKD", heading).encode("ascii", "ignore").decode("ascii")
    text = re.sub(r"[^\w\s-]", "", text).strip().lower()
    return re.sub(r"[-\s]+", "-", text)


def _without_fences(markdown: str) -> str:
    return _FENCE.sub("", markdown)


def anchors(markdown: str) -> set[str]:
    """Anchors of the headings of a page (headings inside code fences are not headings)."""
    return {slugify(text) for _, text in _HEADING.findall(_without_fences(markdown))}


def broken_links(page: Path, root: Path = ROOT) -> list[str]:
    """Relative links of ``page`` whose file or heading anchor does not exist, one line each (paths from ``root``)."""
    problems = []
    text = page.read_text(encoding="utf-8")
    for match in _LINK.finditer(_without_fences(text)):
        target = match.group(1) or match.group(2)
        if re.match(r"^[a-z]+:", target):  # http:, https:, mailto:
            continue
        path_part, _, anchor = target.partition("#")
        destination = (page.parent / path_part).resolve() if path_part else page
        if not destination.exists():
            problems.append(f"{page.relative_to(root)}: link {target!r}: no file {destination}")
        elif anchor and destination.suffix == ".md":
            if anchor not in anchors(destination.read_text(encoding="utf-8")):
                problems.append(f"{page.relative_to(root)}: link {target!r}: no heading #{anchor} there")
    return problems


def test_mkdocs_build_strict(tmp_path) -> None:
    if importlib.util.find_spec("mkdocs") is None or importlib.util.find_spec("mkdocstrings_handlers") is None:
        pytest.skip("mkdocs / mkdocstrings-python are not installed: pip install -e '.[docs]'")
    site = tmp_path / "site"
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file", str(ROOT / "mkdocs.yml"),
         "--site-dir", str(site)],
        cwd=ROOT, capture_output=True, text=True, env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
    )
    assert result.returncode == 0, f"mkdocs build --strict failed:\n{result.stderr[-4000:]}"
    for page in PAGES:  # use_directory_urls is off: docs/a/b.md -> site/a/b.html
        assert (site / page.relative_to(DOCS).with_suffix(".html")).exists(), f"{page} was not built"
    # the API reference is rendered from the docstrings, not left as bare ::: lines
    adapters = (site / "reference" / "adapters.html").read_text(encoding="utf-8")
    assert 'id="mamihoi.adapters.gapa.GAPA"' in adapters and ":::" not in adapters


#: mamihoi's deprecation messages start with the deprecated API's owner and say "deprecated" (``MaMiHOI: flat
#: keywords are deprecated``, ``sample(): known= is deprecated``); third-party ones (numpy, Lightning) are left alone
_OUR_DEPRECATION = (r"(MaMiHOI|sample\(\)|CLIPTextEncoder|HOIDataModule|conditions_from_batch|DiffusionObjective|"
                    r"\w*Guidance|SamplerOptions)[.: ].*\bdeprecated\b|HOIDiffusionModule\(\w+=\.\.\.\) is deprecated")


#: pages whose examples may still call deprecated names: generate-and-view.md is being rewritten on another branch
#: (it builds its model with flat keywords); take it out of this set when that branch lands
DEPRECATIONS_ALLOWED: set[str] = set()


@contextmanager
def deprecations_as_errors(enabled: bool = True):
    """Turn mamihoi's DeprecationWarnings into errors inside the block (unless ``enabled`` is False)."""
    with warnings.catch_warnings():
        if enabled:
            warnings.filterwarnings("error", message=_OUR_DEPRECATION, category=DeprecationWarning)
        yield


def test_deprecated_names_fail_an_example() -> None:
    """The filter above is not vacuous: a flat keyword and ``known=`` both raise inside it."""
    import torch

    from mamihoi.diffusion import sample
    from mamihoi.models import MaMiHOI

    with deprecations_as_errors(), pytest.raises(DeprecationWarning, match="flat keywords"):
        with torch.device("meta"):
            MaMiHOI.paper("baseline", depth=1)
    from mamihoi.lightning import HOIDiffusionModule

    with deprecations_as_errors(), pytest.raises(DeprecationWarning, match="sample_seed"):
        with torch.device("meta"):
            HOIDiffusionModule(MaMiHOI.paper("baseline"), sample_seed=1)
    zeros = torch.zeros(1, 2, 220)
    with deprecations_as_errors(), pytest.raises(DeprecationWarning, match="known="):
        sample(lambda x, t, c: x, {}, (1, 2, 220), steps=1, known=zeros, known_mask=zeros.bool())


def _command_lines(text: str) -> list[str]:
    """The ``mamihoi ...`` lines of the bash/text fences of a page, backslash continuations joined."""
    lines = []
    for fence in re.findall(r"^```(?:bash|text)\n(.*?)^```", text, re.S | re.M):
        for line in fence.replace("\\\n", " ").splitlines():
            if line.startswith("mamihoi ") and "--config" in line:
                lines.append(line.split("#", 1)[0])
    return lines


def test_commands_give_overlays_after_their_base(monkeypatch) -> None:
    from mamihoi.config_files import check_overlays

    monkeypatch.chdir(ROOT)  # the commands name configs/*.yaml of the checkout
    assert check_overlays(shlex.split("mamihoi fit --config configs/chois.yaml")[2:]), "the check is vacuous"
    found, problems = 0, []
    for page in [*PAGES, ROOT / "README.md"]:
        for line in _command_lines(page.read_text(encoding="utf-8")):
            found += 1
            message = check_overlays(shlex.split(line)[2:])
            if message:
                problems.append(f"{page.relative_to(ROOT)}: {line.strip()}: {message}")
    assert found >= 10, f"only {found} mamihoi command lines found in the docs: is the parser broken?"
    assert not problems, "\n".join(problems)


def test_docs_have_examples() -> None:
    runnable = [page for page in PAGES if _PYTHON_BLOCK.search(page.read_text(encoding="utf-8"))]
    assert len(runnable) >= 8, f"the docs lost their runnable examples: {runnable}"


@pytest.mark.parametrize("page", [p for p in PAGES if _PYTHON_BLOCK.search(p.read_text(encoding="utf-8"))],
                         ids=lambda p: str(p.relative_to(DOCS)))
def test_page_python_blocks_run(page: Path, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    namespace = {"__name__": f"docs_{page.stem}"}
    with deprecations_as_errors(str(page.relative_to(DOCS)) not in DEPRECATIONS_ALLOWED):
        for index, code in enumerate(_PYTHON_BLOCK.findall(page.read_text(encoding="utf-8"))):
            exec(compile(code, f"{page.relative_to(ROOT)}[python block {index}]", "exec"), namespace)


@pytest.mark.parametrize("page", [*PAGES, ROOT / "README.md"], ids=lambda p: str(p.relative_to(ROOT)))
def test_fences_are_tagged(page: Path) -> None:
    tags = _FENCE.findall(page.read_text(encoding="utf-8"))
    wrong = [tag or "(untagged)" for tag in tags if tag not in FENCE_LANGUAGES]
    assert not wrong, f"{page.relative_to(ROOT)}: fences must be python (run), yaml (parsed), text or bash (shown): {wrong}"


@pytest.mark.parametrize("page", [*PAGES, ROOT / "README.md"], ids=lambda p: str(p.relative_to(ROOT)))
def test_internal_links_resolve(page: Path) -> None:
    problems = broken_links(page)
    assert not problems, "\n".join(problems)


def test_link_checker_finds_broken_links(tmp_path) -> None:
    """The checker above is not vacuous: a missing file and a missing heading are both reported."""
    (tmp_path / "other.md").write_text("# Other page\n\n## `FS_cm`: foot sliding\n", encoding="utf-8")
    page = tmp_path / "page.md"
    page.write_text("[ok](other.md#fs_cm-foot-sliding) [gone](missing.md) [bad](other.md#nowhere)\n"
                    "```text\n[in a fence](ignored.md)\n```\n[web](https://example.org)\n", encoding="utf-8")
    problems = broken_links(page, root=tmp_path)
    assert len(problems) == 2 and "missing.md" in problems[0] and "#nowhere" in problems[1], problems


def test_readme_is_a_front_door() -> None:
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    assert len(lines) < 250, f"README.md has {len(lines)} lines: move reference material into docs/"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_yaml_blocks_parse(page):
    import yaml

    for block in re.findall(r"^```yaml\n(.*?)^```", page.read_text(encoding="utf-8"), re.S | re.M):
        assert isinstance(yaml.safe_load(block), dict), f"{page.relative_to(ROOT)}: a yaml block is not a mapping"
