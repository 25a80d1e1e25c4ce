"""Allows ``python -m drake_shapeservo`` as an alias of ``drake-shapeservo``."""

from drake_shapeservo.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
