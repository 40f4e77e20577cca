"""What the CLI tests share: run the entry point in-process, check a one-line error."""

from __future__ import annotations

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


def one_line_error(code, err, *words):
    """Exit code 2, no traceback, one line ``error: ...`` (pre-flight lines aside) containing ``words``."""
    assert code == 2, (code, err)
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("pre-flight")]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]
