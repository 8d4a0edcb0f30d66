"""Write tests/module_seconds.json from a JUnit XML of a whole run (`python -m pytest
--junitxml=J.xml`): each test module's summed test time, which tests/conftest.py uses to start
the slowest modules first. Run it after a quiet full run when modules grow or move."""

from __future__ import annotations

import json
import sys
import xml.etree.ElementTree as ET
from collections import defaultdict
from pathlib import Path


def module_seconds(junit_xml: Path) -> dict[str, float]:
    out: dict[str, float] = defaultdict(float)
    for case in ET.parse(junit_xml).getroot().iter("testcase"):
        # classname "tests.app.test_browser" (or "...test_x.TestClass") -> tests/app/test_browser.py
        parts = case.get("classname", "").split(".")
        while parts and not parts[-1].startswith("test_"):
            parts.pop()
        if parts:
            out["/".join(parts) + ".py"] += float(case.get("time", 0.0))
    return {m: round(t, 1) for m, t in sorted(out.items(), key=lambda kv: -kv[1])}


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python tests/module_seconds.py JUNIT.xml")
    dest = Path(__file__).with_name("module_seconds.json")
    dest.write_text(json.dumps(module_seconds(Path(sys.argv[1])), indent=1) + "\n")
    print(f"wrote {dest}")
