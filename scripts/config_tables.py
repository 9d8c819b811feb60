"""Print the README's settings tables (markdown) from the config dataclasses' docstrings.

    .venv/bin/python scripts/config_tables.py > /tmp/tables.md
"""

from __future__ import annotations

import json
import math

from navrl.config import RunConfig, describe


def cell(value: object) -> str:
    if isinstance(value, float) and math.isclose(value, 2 * math.pi):
        return "`6.283…` (2π)"
    text = json.dumps(value)
    return f"`{text if len(text) <= 40 else text[:37] + '…'}`"


def main() -> None:
    sections: dict[str, list[dict]] = {}
    for row in describe(RunConfig):
        sections.setdefault(row["key"].split(".")[0], []).append(row)
    for name, rows in sections.items():
        print(f"\n#### `{name}`\n\n| key | default | meaning |\n|---|---|---|")
        for row in rows:
            print(f"| `{row['key']}` | {cell(row['default'])} | {row['help']} |")


if __name__ == "__main__":
    main()
