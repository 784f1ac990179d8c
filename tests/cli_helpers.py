"""Running the ``ha`` command in the test process: its exit status and what it said."""
from ha_lab import cli


def ha(capsys, *argv) -> tuple[int, list[str]]:
    """(exit status, the non-blank stderr lines, progress bars left out) of ``ha ARGV``,
    argparse's refusals (SystemExit) included."""
    try:
        code = cli.main([str(a) for a in argv])
    except SystemExit as exit_:
        code = exit_.code
    err = [ln for ln in capsys.readouterr().err.splitlines()
           if ln.strip() and "it/s" not in ln and "ep/s" not in ln]
    return code, err


def refused(capsys, *argv) -> tuple[int, str]:
    """(exit status, the last stderr line) of ``ha ARGV``."""
    code, err = ha(capsys, *argv)
    return code, err[-1] if err else ""
