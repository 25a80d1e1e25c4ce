"""Allows ``python -m drake_shapeservo`` as an alias of ``drake-shapeservo``."""

from drake_shapeservo.cli import ConsoleMain

if __name__ == "__main__":
    ConsoleMain()
