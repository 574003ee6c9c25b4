import pytest


@pytest.fixture()
def run_cli(capsys):
    """Run ``myrmb ARGS`` in-process; return (exit code, stdout, stderr)."""
    from myrmb_data.cli import main

    def run(*args: str):
        code = 0
        try:
            main([str(a) for a in args])
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
        out = capsys.readouterr()
        return code, out.out, out.err

    return run
