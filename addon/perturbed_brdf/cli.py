"""``perturbed-brdf``: the headless jobs (bake, verify, benchmark, compare, reports, packaging).

Each subcommand imports what it needs when it runs, so ``--help`` is instant.
"""
from __future__ import annotations

import argparse
import re
import signal
import sys
import textwrap
from pathlib import Path

from .jobs.refusal import CANCELLED, FAILED, INTERRUPTED, REFUSED, Cancelled, Failed, Refused


class _Formatter(argparse.RawDescriptionHelpFormatter):
    """Help text wrapped at spaces only: an option inside it ("--strength 8") stays whole."""

    def _split_lines(self, text, width):
        return textwrap.wrap(" ".join(text.split()), width, break_on_hyphens=False)


class _Parser(argparse.ArgumentParser):
    """An argument error is one line naming the subcommand (not argparse's usage block), exit 2."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _Formatter)
        super().__init__(*args, **kwargs)

    def error(self, message):
        self.exit(REFUSED, f"{self.prog}: {message} (see {self.prog} --help)\n")


def _sine_report(args: argparse.Namespace) -> int:
    from .jobs import refusal
    from .reports import sine_report
    refusal.writable_folder(args.out)
    r = sine_report.write(Path(args.out), with_cost=not args.no_cost, grid=args.grid)
    bad = [c["id"] for c in r["claims"] if not c["reproduced"]]
    print(f"sine report written to {args.out}/sine_report.md (+ .json, sine_error.png, radiance_error.png)")
    print(f"paper claims reproduced: {len(r['claims']) - len(bad)}/{len(r['claims'])}"
          + (f" (not: {', '.join(bad)})" if bad else ""))
    return 0


def _grid_points(text: str) -> int:
    n = int(text)
    if n < 1001:
        raise argparse.ArgumentTypeError(f"{n} points is too coarse for maximum errors; give at least 1001")
    return n


def _report(args: argparse.Namespace) -> int:
    """The main job: the comparison report on the built-in scenes (``compare`` with defaults)."""
    from .jobs import compare
    p = argparse.ArgumentParser()
    compare.add_arguments(p)
    cargs = p.parse_args(["--out", args.out] + (["--quick"] if args.quick else [])
                         + (["--no-cache"] if args.no_cache else []) + (["--dry-run"] if args.dry_run else [])
                         + (["--no-instructions"] if args.no_instructions else []))
    return compare.run(cargs)


def plain(text: str | None) -> str | None:
    """Docstring text as ``--help`` shows it: no reStructuredText literals or emphasis."""
    if text is None:
        return None
    return re.sub(r"``([^`]+)``", r"\1", text).replace("**", "")


def _first_paragraph(doc: str) -> str:
    return plain(" ".join(doc.strip().split("\n\n")[0].split()))


def _add_job(sub, name: str, job, help_: str) -> None:
    """A subcommand from a job module: its docstring's first paragraph, EPILOG, add_arguments, run."""
    p = sub.add_parser(name, help=help_, description=_first_paragraph(job.__doc__),
                       epilog=plain(getattr(job, "EPILOG", None)))
    job.add_arguments(p)
    p.set_defaults(func=job.run)


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="perturbed-brdf", description=_first_paragraph(__doc__))
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)

    p = sub.add_parser("sine-report", help="the paper's accuracy table, plots and cost per evaluation",
                       description="Reproduce the paper's accuracy claims on dense grids; write "
                                   "sine_report.md/.json, sine_error.png and radiance_error.png.")
    p.add_argument("--out", default="out/sine-report", help="output folder (created if missing; default out/sine-report)")
    p.add_argument("--no-cost", action="store_true", help="skip the compiled cost benchmark")
    p.add_argument("--grid", type=_grid_points, default=2_000_001,
                   help="points per dense error grid (default 2000001, what the README's numbers use)")
    p.set_defaults(func=_sine_report)

    from .jobs import bake as bake_job
    p = sub.add_parser("bake", help="bake cosine-offset maps from height or normal maps",
                       description="Bake cosine-offset maps from height or normal maps.",
                       epilog=plain(bake_job.EPILOG))
    bake_job.add_arguments(p)
    p.set_defaults(func=bake_job.run)

    from .jobs import batch, bench_osl, build_extension, compare, verify_nodes, verify_osl
    from .jobs import convert as convert_job
    for name, job, help_ in (
            ("convert", convert_job, "convert a scene file's textured materials to Perturbed BRDF (.blend, .glb, .gltf)"),
            ("verify-osl", verify_osl, "render test patterns with Cycles OSL; compare with the core per pixel"),
            ("verify-nodes", verify_nodes, "render the node-group material (SVM) and compare with the OSL shader"),
            ("bench-osl", bench_osl, "time every method x sine inside Cycles OSL, as ratios to classic"),
            ("build-extension", build_extension, "build the Blender extension zip and validate it"),
            ("compare", compare, "render the built-in scenes or your scene file with every variant; speed against error"),
            ("batch", batch, "bake, convert or compare a whole library on Dask: every core, or a cluster")):
        _add_job(sub, name, job, help_)

    p = sub.add_parser("report", help="the main job (what ./run report runs): compare with its defaults")
    p.add_argument("--out", default="out", help="output folder (default: out)")
    p.add_argument("--quick", action="store_true", help="the quick comparison")
    p.add_argument("--no-cache", action="store_true",
                   help="render the truth and count the instructions afresh (see compare --no-cache)")
    p.add_argument("--no-instructions", action="store_true",
                   help="no instruction counts (see compare --instructions; counted by default, cached)")
    p.add_argument("--dry-run", action="store_true", help="check and say what would run (see compare --dry-run)")
    p.set_defaults(func=_report)
    return ap


def _subcommands(ap: argparse.ArgumentParser) -> dict[str, tuple[str, argparse.ArgumentParser]]:
    sub = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    helps = {c.dest: c.help for c in sub._choices_actions}
    return {name: (helps.get(name, ""), p) for name, p in sub.choices.items()}


def _options(p: argparse.ArgumentParser) -> list[tuple[str, str]]:
    """(flags, help with its defaults filled in) of every argument but --help."""
    fmt = p._get_formatter()
    return [(", ".join(a.option_strings) or (a.metavar or a.dest), fmt._expand_help(a) if a.help else "")
            for a in p._actions if not isinstance(a, argparse._HelpAction)]


def reference() -> str:
    """docs/cli.md: every subcommand with its description and options, as ``--help`` gives them."""
    lines = ["# The command line", "",
             "`perturbed-brdf COMMAND --help` gives the same; this page is generated from it "
             "(`scripts/update_cli_reference.py`), and a test fails when it is stale.", ""]
    for name, (help_, p) in _subcommands(build_parser()).items():
        lines += [f"## `perturbed-brdf {name}`", "", p.description or help_, ""]
        lines += [f"- `{flags}`: {text}" for flags, text in _options(p)]
        lines.append("")
    return "\n".join(lines)


def summary() -> str:
    """The README's list: each subcommand, what it does and its options' names."""
    out = []
    for name, (help_, p) in _subcommands(build_parser()).items():
        names = [f.split(", ")[-1] for f, _ in _options(p) if f.startswith("-")]
        out.append(f"- `{name}`: {help_}. Options: " + ", ".join(f"`{n}`" for n in names) + ".")
    return "\n".join(out)


def _cancel(signum, frame):
    raise Cancelled()


def _lost_interrupt(hook):
    """An unraisable-exception hook that delivers again a Ctrl-C or SIGTERM whose exception
    Python swallowed: raised inside a finalizer or a weakref callback ("Exception ignored in"),
    it stopped nothing (a batch ran on to its end and exited 0). Delivered from a thread a
    moment later, when the main thread is out of the finalizer (from within, it would be
    swallowed again). Others go to ``hook``."""
    import threading

    def unraisable(u):
        if isinstance(u.exc_value, KeyboardInterrupt):  # Cancelled is one
            sig = signal.SIGTERM if isinstance(u.exc_value, Cancelled) else signal.SIGINT
            # to the main thread itself, so that a wait it is in is interrupted as by the first
            threading.Timer(0.05, signal.pthread_kill, (threading.main_thread().ident, sig)).start()
        else:
            hook(u)
    return unraisable


def _parse(argv: list[str] | None) -> argparse.Namespace:
    """The arguments; an unknown option is the subcommand's error, named by its own parser."""
    ap = build_parser()
    args, extra = ap.parse_known_args(argv)
    if extra:
        _subcommands(ap)[args.command][1].error(f"unrecognized arguments: {' '.join(extra)}")
    return args


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand; its exit status follows ``jobs.refusal``'s rule."""
    args = _parse(argv)
    signal.signal(signal.SIGTERM, _cancel)
    hook, sys.unraisablehook = sys.unraisablehook, _lost_interrupt(sys.unraisablehook)
    try:
        return _run(args, f"perturbed-brdf {args.command}")
    finally:
        sys.unraisablehook = hook


def _run(args: argparse.Namespace, prog: str) -> int:
    """The subcommand's exit status, its exceptions turned into ``jobs.refusal``'s statuses."""
    try:
        return int(args.func(args) or 0)
    except Refused as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return REFUSED
    except Cancelled:
        print(f"{prog}: cancelled (SIGTERM)", file=sys.stderr)
        return CANCELLED
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return INTERRUPTED
    except (Failed, OSError) as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return FAILED


if __name__ == "__main__":
    sys.exit(main())
