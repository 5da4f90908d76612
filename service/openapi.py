"""Writes openapi/openapi.json from the app: ``python -m service.openapi`` (or ``--check``)."""

import argparse
import json
import sys
from pathlib import Path

from service.config import Settings
from service.main import create_app

OPENAPI_PATH = Path(__file__).resolve().parent.parent / "openapi" / "openapi.json"


def render() -> str:
    """The app's OpenAPI document as committed: sorted keys, two-space indent."""
    spec = create_app(Settings(database_url="sqlite://")).openapi()
    return json.dumps(spec, indent=2, sort_keys=True) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Write (or with --check, compare) the committed document."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--check", action="store_true", help="exit 1 if the file is stale")
    args = parser.parse_args(argv)
    text = render()
    if args.check:
        stale = not OPENAPI_PATH.exists() or OPENAPI_PATH.read_text() != text
        print(f"{OPENAPI_PATH}: {'stale' if stale else 'up to date'}")
        return 1 if stale else 0
    OPENAPI_PATH.parent.mkdir(exist_ok=True)
    OPENAPI_PATH.write_text(text)
    print(f"wrote {OPENAPI_PATH}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
