"""Command line: ``python -m skrpca demo`` (or ``skrpca demo``).

Runs the paper's experiment (:func:`skrpca._demo.run_demo`): train on a few
poses, represent the others in the LBO basis, PCA and the regularized basis,
print the per-pose error table and write figures.
"""

import argparse
import sys

__all__ = ["main"]


def _parser():
    from ._demo import DATASETS, DEFAULT_MU_GRID

    parser = argparse.ArgumentParser(
        prog="skrpca",
        description="Regularized PCA (Aflalo & Kimmel) on meshes and point clouds.",
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")
    demo = commands.add_parser(
        "demo",
        help="reproduce the paper's horse experiment (Figures 1 and 4)",
        description=(
            "Train on a few poses of one shape; represent the other poses with the LBO "
            "basis of the first training pose, PCA of the training poses, and the "
            "regularized (hybrid) basis with mu chosen by leave-one-pose-out "
            "cross-validation on the training poses. Prints the error of each test pose "
            "(area-weighted RMS, percent of its bounding-box diagonal) and writes "
            "errors.csv and PNG figures."
        ),
    )
    demo.add_argument(
        "--dataset", choices=DATASETS, default="auto",
        help="pose set; 'auto' (default) is the TOSCA horse when its data file is "
             "installed, else the synthetic shape",
    )
    demo.add_argument(
        "--meshes", nargs="+", metavar="FILE",
        help="your own poses: .obj/.off/.ply files of one shape with one connectivity "
             "(replaces --dataset)",
    )
    demo.add_argument(
        "--train", nargs="+", metavar="POSE",
        help="training poses, by name or index (default: the first two)",
    )
    demo.add_argument(
        "--test", nargs="+", metavar="POSE",
        help="test poses, by name or index (default: all others; the gallop frames "
             "for the Sumner horse)",
    )
    demo.add_argument(
        "--n-components", type=int, default=100, metavar="N",
        help="basis size (default: 100)",
    )
    demo.add_argument(
        "--mu-grid", type=float, nargs="+", metavar="MU",
        help="values of mu for cross-validation (default: "
             + " ".join(f"{mu:g}" for mu in DEFAULT_MU_GRID) + ")",
    )
    demo.add_argument(
        "--align", action="store_true",
        help="rigidly align all poses to the first training pose first",
    )
    demo.add_argument(
        "--output", default="skrpca-demo", metavar="FOLDER",
        help="folder for errors.csv and the figures (default: ./skrpca-demo)",
    )
    demo.add_argument("--no-figures", action="store_true", help="do not draw figures")
    demo.add_argument("--quiet", action="store_true", help="print only the table")
    return parser


def main(argv=None):
    """Run the command line; returns the exit status.

    Parameters
    ----------
    argv : list of str, default=None
        The arguments (``sys.argv[1:]`` if ``None``).

    Returns
    -------
    status : int
        0 on success, 2 for bad usage or input.
    """
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    from ._demo import run_demo
    from ._solvers import ConvergenceError

    try:
        result = run_demo(
            args.dataset,
            meshes=args.meshes,
            train=args.train,
            test=args.test,
            n_components=args.n_components,
            mu_grid=args.mu_grid,
            align=args.align,
            output=args.output,
            figures=not args.no_figures,
            verbose=not args.quiet,
        )
    except (ValueError, TypeError, OSError, ImportError, ConvergenceError) as exc:
        # (OSError: a file that cannot be read, an output folder that cannot be made)
        print(f"skrpca demo: error: {exc}", file=sys.stderr)
        return 2
    if args.quiet:
        print(result.table())
    return 0


if __name__ == "__main__":
    sys.exit(main())
