"""The ``lobench`` console command: lo_core's commands plus the service's."""

from __future__ import annotations

from lo_core.cli import app


def main() -> None:
    app()


if __name__ == "__main__":
    main()
