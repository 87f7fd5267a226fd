"""The command line as a person reads it: ``--help`` in plain text with every option explained,
and every option named in the README's manual or docs/ (and nothing named there that no command
or script has). Version-independent, no bpy."""
import argparse
import re
from pathlib import Path

from conftest import ROOT
from perturbed_brdf import cli


def _subparsers():
    ap = cli.build_parser()
    return next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction)).choices


def _manual() -> str:
    return (ROOT / "README.md").read_text() + "".join(p.read_text() for p in sorted((ROOT / "docs").glob("*.md")))


def test_help_is_plain_text_and_every_option_has_a_help_string():
    subs = _subparsers()
    assert {"bake", "convert", "compare", "report", "verify-osl", "verify-nodes", "bench-osl"} <= set(subs)
    for name, p in subs.items():
        text = p.format_help()
        assert "``" not in text and "**" not in text and "`" not in text, (name, text)
        for a in p._actions:
            assert isinstance(a, argparse._HelpAction) or (a.help or "").strip(), (name, a.option_strings or a.dest)
    # the description is the docstring's whole first sentence, not its first line
    assert subs["compare"].description.rstrip().endswith(".")


def test_every_option_is_in_the_manual_and_the_manual_names_no_other():
    text = _manual()
    for name, p in _subparsers().items():
        for a in p._actions:
            for o in a.option_strings:
                if o.startswith("--") and o != "--help":
                    assert re.search(re.escape(o) + r"(?![\w-])", text), f"{name} {o} is not in README.md or docs/"
    known = {o for p in _subparsers().values() for a in p._actions for o in a.option_strings}
    for f in [*ROOT.glob("scripts/*.py"), *ROOT.glob("examples/*.py"), *ROOT.glob("addon/perturbed_brdf/**/*.py")]:
        known |= set(re.findall(r"\"(--[a-z0-9-]+)\"", f.read_text()))  # the scripts' own flags
    known |= {"--command", "--output-dir", "--repo", "--enable",  # Blender's own: blender --command extension
              "--background", "--python"}                       # build --output-dir, install-file; --python
    known |= {"--nworkers", "--nthreads", "--death-timeout"}  # Dask's own: dask worker ADDRESS --nworkers 1 ...
    known |= {"--inclusive"}  # callgrind_annotate's own: callgrind_annotate --inclusive=yes DUMP
    known |= {"--dist", "--no-loadscope-reorder"}  # pytest-xdist's own, which run passes (docs/development.md)
    named = set(re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", text))
    assert not named - known, f"the manual names options no command or script has: {sorted(named - known)}"


def test_the_generated_reference_is_current():
    assert (ROOT / "docs" / "cli.md").read_text() == cli.reference(), "run scripts/update_cli_reference.py"
    block = re.search(r"<!-- cli:start.*?-->\n(.*?)\n<!-- cli:end -->", (ROOT / "README.md").read_text(), re.S)
    assert block and block.group(1) == cli.summary(), "run scripts/update_cli_reference.py"
