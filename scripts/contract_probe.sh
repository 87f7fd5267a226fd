#!/bin/bash
# What a change touches (issue 12's counts): in a scratch copy of the working tree, add one
# table-kind sine and one layout of existing parts, each with ONE edit of ONE code file;
# regenerate the headers; then verify-osl, verify-nodes and the header / C-kernel tests run
# over every case, the new ones included. Usage: scripts/contract_probe.sh [SCRATCH_DIR]
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
py="$root/.venv/bin/python"
probe=${1:-$(mktemp -d -t pb_probe_XXXX)}
mkdir -p "$probe" && cd "$root"
tar --exclude='./.venv*' --exclude='./out' --exclude='./dist' --exclude='./.git' -cf - . | tar -xf - -C "$probe"
cd "$probe" && git init -q && git add -A && git -c user.email=p@p -c user.name=p commit -qm base
python3 - <<'PY'
import pathlib
p = pathlib.Path("addon/perturbed_brdf/core/sines.py"); s = p.read_text()
a = '''                   "division-free: two Newton steps on 1/sqrt(S), sin = S y", RSQRT2),
    )'''
assert a in s
s = s.replace(a, '''                   "division-free: two Newton steps on 1/sqrt(S), sin = S y", RSQRT2),
        SineMethod("heron2_probe", lambda c, dtype: eval_ranged_seed(c, TUNED_HERON2, dtype),
                   _seed_ops(TUNED_HERON2), "ours", "probe: heron2_tuned's table again", TUNED_HERON2),
    )''', 1)
p.write_text(s)
p = pathlib.Path("addon/perturbed_brdf/core/bake.py"); s = p.read_text()
for a, b in (('''    "cos_dxdy": ("cos", "sdx", "sdy"),\n}''', '''    "cos_dxdy": ("cos", "sdx", "sdy"),\n    "tilt_cos_sin": ("dx", "dy", "cos", "sin"),\n}'''),
             ('''no normalization",\n}''', '''no normalization",\n    "tilt_cos_sin": "probe: the tilt first",\n}''')):
    assert a in s, a
    s = s.replace(a, b, 1)
p.write_text(s)
PY
echo "== code files the two changes touched:"; git diff --stat
"$py" -c "import sys; sys.path.insert(0, 'addon'); from perturbed_brdf.core import osl_source; sys.exit(osl_source.main(['--write']))"
echo "== after regenerating:"; git status --short
export PYTHONPATH="$probe"/addon
"$py" -m perturbed_brdf.cli verify-osl --out "$probe"/vo --quick --views top 2>&1 | grep "^verify-osl:"
"$py" -m perturbed_brdf.cli verify-nodes --out "$probe"/vn --quick --views top --no-eevee 2>&1 | tail -1
"$py" -c "
import json; r=json.load(open('"$probe"/vn/verify_nodes.json'))
print('new cases checked:', sorted({(c['method'], c['sine'], c['sine_dg'], c['layout']) for c in r['cases'] if 'probe' in c['sine'] or c['layout']=='tilt_cos_sin'}))"
cd "$probe" && "$py" -m pytest -q -p no:cacheprovider tests/test_osl.py -k "header or selector or number or compiles" tests/test_sine_report.py -k "compiled or header or selector or number or compiles" 2>&1 | tail -1
