"""Test helper: run the command line in process and check its output.

Shared by the tests of the command line (tests/test_cli*.py).
"""

import json

from drake_shapeservo.cli import main


def RunMain(capsys, argv):
    """Runs ``main(argv)``; returns (exit code, stdout, stderr)."""
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def RunJson(capsys, argv):
    """Runs ``main([*argv, "--json"])``; returns the one JSON object."""
    rc, out, err = RunMain(capsys, [*argv, "--json"])
    assert rc == 0, err
    assert err == ""
    lines = out.strip().splitlines()
    assert len(lines) == 1  # one object, one line, for machines
    return json.loads(lines[0])


def AssertOneLineError(capsys, argv, *fragments, code=2):
    """Checks that ``main(argv)`` exits with ``code`` and one stderr line.

    The line names the subcommand (``argv[0]``) and contains every one of
    ``fragments``; nothing goes to stdout. Returns the line.
    """
    rc, out, err = RunMain(capsys, argv)
    assert rc == code, err
    assert out == ""
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert err.startswith(f"drake-shapeservo {argv[0]}: error: "), err
    for fragment in fragments:
        assert fragment in err
    return err
