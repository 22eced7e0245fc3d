"""The Python snippets of the README and of the user guide run as scripts."""

import re
from pathlib import Path

import numpy as np
import pytest
from sklearn.utils import Bunch

from skrpca import cotangent_laplacian, poses_to_samples
from skrpca.datasets import make_icosphere

ROOT = Path(__file__).resolve().parent.parent


def python_blocks(path):
    """The ```python blocks of a Markdown file, with the line each starts on."""
    text = path.read_text(encoding="utf-8")
    blocks = []
    for match in re.finditer(r"^```python\n(.*?)^```$", text, flags=re.M | re.S):
        blocks.append((text.count("\n", 0, match.start()) + 2, match.group(1)))
    return blocks


def run(source, name, namespace):
    exec(compile(source, name, "exec"), namespace)


def test_the_blocks_are_found():
    assert len(python_blocks(ROOT / "README.md")) == 1
    assert len(python_blocks(ROOT / "docs" / "guide.md")) >= 5


@pytest.mark.slow
def test_readme_snippet_runs_as_a_script(capsys):
    (line, source), = python_blocks(ROOT / "README.md")
    run(source, f"README.md:{line}", {"__name__": "__main__"})
    printed = capsys.readouterr().out
    # It ends by printing the chosen parameters and the shape of the coordinates.
    assert re.search(r"\{'mu': .*'n_components': \d+\} \(24, \d+\)", printed), printed


@pytest.mark.slow
def test_guide_snippets_run_as_scripts(tmp_path, monkeypatch):
    """Each block in turn, in one namespace, as a reader runs them one after the other.

    What the guide takes from the README (the ``horse``, its rows ``X`` and its
    ``laplacian``) comes from a small synthetic pose set, so that the grids run in
    seconds.
    """
    monkeypatch.chdir(tmp_path)  # the joblib snippet writes a file, the bank's reads one
    V, F = make_icosphere(2, bumps=0.1, random_state=0)  # 162 vertices
    rng = np.random.default_rng(0)
    vertices = np.stack([V * (1 + 0.2 * rng.normal(size=3)) + 0.05 * np.sin(3 * V[:, [1]])
                         for _ in range(8)])
    X = poses_to_samples(vertices)
    np.save(tmp_path / "bank.npy", X.astype(np.float32))  # the shape bank's file
    namespace = {"__name__": "__main__", "laplacian": cotangent_laplacian((V, F)), "X": X,
                 "horse": Bunch(vertices=vertices, faces=F)}
    ran = 0
    for line, source in python_blocks(ROOT / "docs" / "guide.md"):
        if "dask.distributed" in source:
            continue  # needs a cluster: test_estimator runs it on a LocalCluster
        run(source, f"docs/guide.md:{line}", namespace)
        ran += 1
    assert ran >= 4
    # What the snippets left behind is what they say.
    assert not np.isnan(namespace["completed"]).any()
    assert namespace["Z"].shape == (24, namespace["search"].best_params_["n_components"])


EXAMPLES = sorted((ROOT / "examples").glob("plot_*.py"))
SHOW_OR_SAVE = "# On screen, or, run as a script without a display"


@pytest.mark.parametrize("path", [p for p in EXAMPLES if SHOW_OR_SAVE in p.read_text()],
                         ids=lambda p: p.stem)
def test_examples_save_their_figures_when_run_without_a_display(path, tmp_path, monkeypatch):
    import sys

    import matplotlib.pyplot as plt

    tail = path.read_text()[path.read_text().index(SHOW_OR_SAVE):]
    monkeypatch.chdir(tmp_path)
    plt.switch_backend("agg")  # no display
    shown = []
    monkeypatch.setattr(plt, "show", lambda *a, **k: shown.append(True))
    plt.close("all")
    try:
        for _ in range(2):
            plt.figure().gca().plot([0, 1], [1, 0])
        namespace = {"__file__": str(path), "__name__": "__main__"}
        monkeypatch.delitem(sys.modules, "sphinx_gallery", raising=False)
        exec(compile("import sys\nfrom pathlib import Path\nimport matplotlib.pyplot as plt\n"
                     + tail, str(path), "exec"), namespace)
        numbers = plt.get_fignums()
        assert sorted(p.name for p in tmp_path.iterdir()) == [
            f"{path.stem}_{n}.png" for n in numbers]
        assert all((tmp_path / f"{path.stem}_{n}.png").read_bytes()[:4] == b"\x89PNG"
                   for n in numbers)
        assert not shown
        # Under sphinx-gallery, which collects the figures itself, it shows them.
        monkeypatch.setitem(sys.modules, "sphinx_gallery", sys.modules[__name__])
        for stale in tmp_path.iterdir():
            stale.unlink()
        exec(compile("import sys\nfrom pathlib import Path\nimport matplotlib.pyplot as plt\n"
                     + tail, str(path), "exec"), namespace)
        assert shown and not list(tmp_path.iterdir())
    finally:
        plt.close("all")


def test_every_example_shows_or_saves():
    missing = [p.stem for p in EXAMPLES if SHOW_OR_SAVE not in p.read_text()]
    assert not missing, missing


MARKDOWN = [ROOT / "README.md", ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").glob("*.md"))]


@pytest.mark.parametrize("page", MARKDOWN, ids=lambda p: p.name)
def test_markdown_links_and_images_resolve_without_a_build(page):
    """Relative links and images point to files in the repository, as a Markdown
    viewer (GitHub's) and the Sphinx build both read them."""
    text = re.sub(r"^```.*?^```$", "", page.read_text(encoding="utf-8"), flags=re.M | re.S)
    broken = []
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+:", target) or target.startswith("#"):
            continue  # a URL or an anchor on the page
        if not (page.parent / target.split("#", 1)[0]).exists():
            broken.append(target)
    assert not broken, f"{page.name}: {broken}"
