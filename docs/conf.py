"""Sphinx configuration of the skrpca documentation.

Build the site (it runs the examples of the gallery) with::

    python -m pip install ".[docs]"
    python -m sphinx -W -b html docs docs/_build/html

Add ``-D plot_gallery=0`` to build the pages without running the examples.
"""

import logging
import os

import skrpca

project = "skrpca"
author = "The skrpca developers"
copyright = "2026, the skrpca developers"
release = skrpca.__version__
version = ".".join(release.split(".")[:2])

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.intersphinx",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "numpydoc",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
templates_path = ["_templates"]
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store", "auto_examples/*.ipynb",
                    "auto_examples/*.py", "auto_examples/*.zip", "auto_examples/*.json",
                    "auto_examples/*.md5"]

# -- API reference -----------------------------------------------------------
autosummary_generate = True
autodoc_typehints = "none"
numpydoc_show_class_members = True
numpydoc_class_members_toctree = False
numpydoc_attributes_as_param_list = True

# -- Markdown pages ------------------------------------------------------------
myst_enable_extensions = ["dollarmath", "amsmath"]
myst_heading_anchors = 3

# -- Gallery -----------------------------------------------------------------
sphinx_gallery_conf = {
    "examples_dirs": "../examples",
    "gallery_dirs": "auto_examples",
    "filename_pattern": r"/plot_",
    # A failing example fails the build: every example runs, then the build
    # stops with the list of examples that raised.
    "only_warn_on_example_error": False,
    "abort_on_example_error": False,
    "download_all_examples": False,
    "reference_url": {"skrpca": None},
    "backreferences_dir": None,
    "matplotlib_animations": False,
    "image_scrapers": ("matplotlib",),
    "within_subsection_order": "FileNameSortKey",
    # Show what the examples print, not the repr of a cell's last expression.
    "capture_repr": (),
}

# -- Cross-references to other projects --------------------------------------
# The inventories (objects.inv) are read from the web when the build can reach
# it. Where it cannot (an offline machine, a CI runner without network), a
# copy of a project's inventory placed at docs/_intersphinx/<name>.inv is used
# instead; with neither, references to that project are left as plain text and
# the build goes on (see _InventoryUnreachable below).
_here = os.path.dirname(os.path.abspath(__file__))


def _locations(name):
    local = os.path.join(_here, "_intersphinx", f"{name}.inv")
    return (local, None) if os.path.exists(local) else (None,)


intersphinx_mapping = {
    "python": ("https://docs.python.org/3/", _locations("python")),
    "numpy": ("https://numpy.org/doc/stable/", _locations("numpy")),
    "scipy": ("https://docs.scipy.org/doc/scipy/", _locations("scipy")),
    "sklearn": ("https://scikit-learn.org/stable/", _locations("sklearn")),
    "open3d": ("https://www.open3d.org/docs/release/", _locations("open3d")),
}
intersphinx_timeout = 10


class _InventoryUnreachable(logging.Filter):
    """Report an unreachable inventory as information, not as a warning.

    Sphinx gives that warning no type, so ``suppress_warnings`` cannot name it.
    Only that one message is lowered; every other warning (a broken
    reference inside this site, a docstring numpydoc cannot parse, an example
    that fails) still fails a ``-W`` build. Set
    ``SKRPCA_DOCS_REQUIRE_INVENTORIES=1`` to keep it a warning.
    """

    def filter(self, record):
        if record.levelno == logging.WARNING and str(record.msg).startswith(
            "failed to reach any of the inventories"
        ):
            record.levelno, record.levelname = logging.INFO, "INFO"
            record.msg = f"{record.msg}\n"  # as a warning would, end the line
        return True


if os.environ.get("SKRPCA_DOCS_REQUIRE_INVENTORIES", "") in ("", "0"):
    logging.getLogger("sphinx.sphinx.ext.intersphinx").addFilter(
        _InventoryUnreachable()
    )

# -- HTML --------------------------------------------------------------------
html_theme = "pydata_sphinx_theme"
html_title = f"skrpca {release}"
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
}
html_static_path = []


# -- Every public name has a page --------------------------------------------
def _check_api_pages(app):
    """Warn (an error under -W) if a public name is missing from api.rst."""
    import re

    import skrpca.datasets
    from sphinx.util import logging as sphinx_logging

    listed = set(re.findall(r"^   (\w+)$", open(os.path.join(_here, "api.rst")).read(), re.M))
    for module in (skrpca, skrpca.datasets):
        for name in module.__all__:
            if name.startswith("__") or name == "datasets":
                continue
            if name not in listed:
                sphinx_logging.getLogger(__name__).warning(
                    "%s.%s is public but has no entry in api.rst", module.__name__, name
                )


def setup(app):
    app.connect("builder-inited", _check_api_pages)
