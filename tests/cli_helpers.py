"""What the CLI tests share: run the entry point in-process, read its JSON, check a one-line
error."""

from __future__ import annotations

import json

from auvtune.cli import main


def run(argv, capsys):
    """Run the CLI entry point; return (exit code, stdout, stderr)."""
    code = 0
    try:
        main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def run_json(argv, capsys):
    """Run a command that must succeed (exit code 0) and print one JSON object; return it."""
    code, out, err = run(argv, capsys)
    assert code == 0, err
    return json.loads(out)


def one_line_error(code, err, *words, preflight=True):
    """Exit code 2, no traceback, one line ``error: ...`` containing ``words``.

    ``preflight``: the pre-flight lines of a search may come before it (and blank lines);
    False: the error is all of stderr.
    """
    assert code == 2, (code, err)
    assert "Traceback" not in err
    lines = err.splitlines()
    if preflight:
        lines = [ln for ln in lines if ln.strip() and not ln.startswith("pre-flight")]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]
