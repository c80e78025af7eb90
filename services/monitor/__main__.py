"""``python -m services.monitor``: everything of one station, live, in rerun."""

from __future__ import annotations

from common.service import main_for
from services.monitor.service import Monitor


def main() -> int:
    return main_for(Monitor)


if __name__ == "__main__":
    raise SystemExit(main())
