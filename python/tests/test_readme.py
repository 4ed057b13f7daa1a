"""python/README.md: its example runs as printed, and the documents it points to exist."""

import re
import subprocess
import sys

from conftest import ROOT

README = ROOT / "python" / "README.md"


def test_example_runs_as_printed():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    assert len(blocks) == 1
    r = subprocess.run([sys.executable, "-c", blocks[0]], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    acs, fairness = map(float, r.stdout.split())
    assert 0 < acs < 1 and 0 < fairness <= 1


def test_links():
    text = README.read_text()
    links = re.findall(r"\]\(([^)#]+)\)", text)
    assert "../docs/PYTHON.md" in links
    for link in links:
        assert (README.parent / link).resolve().is_file(), link
    assert "(../python/README.md)" in (ROOT / "docs" / "PYTHON.md").read_text()
    # The install commands it shows are those docs/PYTHON.md shows.
    assert "pip install ./python" in text and 'pip install "./python[test]"' in text
