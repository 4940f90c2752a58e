"""A scenario file up to the 1 MiB cap is answered in seconds within a few hundred MB: its keys
are bounded before the TOML parser (quadratic in a dotted key's parts) sees them, and the
products that size a run (ticks, a sweep's conditions) are bounded too."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from fleet import scenario as sc
from recordings.files import SCENARIO_CAP

# Peak RSS from /proc (VmHWM, this program's own): getrusage's ru_maxrss would carry the
# forking parent's peak across exec.
CHILD = textwrap.dedent("""
    import sys
    from fleet import scenario as sc
    text = sys.stdin.read()
    try:
        sc.parse(text)
        print("ACCEPTED")
    except sc.ScenarioError as e:
        print(str(e).splitlines()[0])
    hwm = [ln for ln in open("/proc/self/status") if ln.startswith("VmHWM:")][0]
    print(int(hwm.split()[1]) // 1024)
""")


@pytest.mark.timeout(60)  # guards a hang; the time itself is the benchmark's to measure
@pytest.mark.parametrize("key", ["a.", '"a".', "a . "])
def test_a_1_mib_dotted_key_is_refused_without_parsing_it(key):
    text = 'name = "x"\n' + key * ((SCENARIO_CAP - 40) // len(key)) + "a = 1\n"
    assert len(text.encode()) <= SCENARIO_CAP
    out = subprocess.run([sys.executable, "-c", CHILD], input=text, capture_output=True,
                         text=True, check=True).stdout.splitlines()
    assert "line 2 has a key of more than 16 dotted parts" in out[0], out
    assert int(out[1]) < 500, f"{out[1]} MB"  # peak RSS of the process that read it


def test_a_long_key_and_the_parts_bound_itself():
    with pytest.raises(sc.ScenarioError, match="more than 1024 characters"):
        sc.parse('name = "x"\n' + "k" * 2000 + " = 1\n")
    deep = ".".join(f"p{i}" for i in range(16))  # 16 parts: no scenario key, but parsed
    with pytest.raises(sc.ScenarioError, match="unknown key"):
        sc.parse(f'name = "x"\n{deep} = 1\n')
    with pytest.raises(sc.ScenarioError, match="more than 16 dotted parts"):
        sc.parse(f'name = "x"\n{deep}.p16 = 1\n')


def test_a_run_too_long_to_plan_is_refused():
    with pytest.raises(sc.ScenarioError, match=r"tick_s = 1.8e\+12 ticks; at most 1,000,000"):
        sc.parse('name = "x"\nmode = "living"\n[living]\ntick_s = 1e-9\n')
    sc.parse('name = "x"\nmode = "living"\n[living]\ntick_s = 2.0\nduration_s = 1999998\n')
    n = list(range(1, 1001))
    with pytest.raises(sc.ScenarioError, match="the sweep has 63,000 conditions"):
        sc.parse(f'name = "x"\n[sweep]\nstrategies = ["rr", "us", "entropy"]\nn = {n}\n'
                 'scenarios = [0]\nbudgets_bytes = [1, 2, 3, 4, 5, 6, 7]\n'
                 'p_encs = ["f32", "f16", "topk"]\n')


def test_old_names_say_the_new_ones():
    with pytest.raises(sc.ScenarioError) as e:
        sc.parse('name = "x"\nmode = "fleet"\n[fleet]\nrobots = 4\n')
    assert 'mode = "living"' in str(e.value) and "[living]" in str(e.value)
