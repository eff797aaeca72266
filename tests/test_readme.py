"""The plant page's variable table (docs/plant.md) is the FMU's own (one source of truth)."""

import re
import subprocess

from conftest import ARMC, ROOT


def test_readme_table_matches_the_fmu():
    table = subprocess.run(
        [str(ARMC), "describe", "phantom_plant", "--markdown"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    page = (ROOT / "docs" / "plant.md").read_text()
    m = re.search(
        r"<!-- BEGIN phantom_plant variables -->\n(.*?)<!-- END phantom_plant variables -->",
        page,
        re.S,
    )
    assert m, "README lacks the phantom_plant variable block"
    assert m.group(1) == table, "regenerate with `armc describe phantom_plant --markdown`"
