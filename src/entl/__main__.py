"""``python -m entl`` (and ``torchrun -m entl train ...``) runs the CLI."""

from entl.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
