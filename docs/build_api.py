"""Write docs/api.md from the docstrings of the public names.

Usage::

    python docs/build_api.py
"""

import inspect
from pathlib import Path

import skrpca
import skrpca.datasets


def section(module, name):
    obj = getattr(module, name)
    qualified = f"{module.__name__}.{name}"
    try:
        signature = str(inspect.signature(obj))
    except (TypeError, ValueError):
        signature = ""
    doc = inspect.getdoc(obj) or ""
    return f"## `{qualified}{signature}`\n\n```text\n{doc}\n```\n"


def main():
    parts = ["# API reference\n",
             "Generated from the docstrings by `python docs/build_api.py`.\n"]
    for module in (skrpca, skrpca.datasets):
        for name in module.__all__:
            if name.startswith("__") or inspect.ismodule(getattr(module, name)):
                continue
            parts.append(section(module, name))
    path = Path(__file__).with_name("api.md")
    path.write_text("\n".join(parts))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
