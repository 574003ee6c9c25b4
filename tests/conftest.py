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


@pytest.fixture(scope="session")
def policy_cache(tmp_path_factory):
    """A private reference-policy cache for the whole session."""
    import os

    path = tmp_path_factory.mktemp("policy-cache")
    old = os.environ.get("MYRMB_CACHE")
    os.environ["MYRMB_CACHE"] = str(path)
    yield path
    if old is None:
        os.environ.pop("MYRMB_CACHE", None)
    else:
        os.environ["MYRMB_CACHE"] = old


@pytest.fixture(scope="session")
def tiny_build(tmp_path_factory, policy_cache):
    """One `--preset tiny` dataset (10 + 10 references, 520 rows) that most build tests share."""
    from myrmb_data.build import BuildConfig, build_dataset
    from myrmb_data.presets import get_preset

    out = tmp_path_factory.mktemp("build") / "tiny.h5"
    summary = build_dataset(out, BuildConfig("synthetic", get_preset("tiny"), seed=0), log=lambda *_: None)
    return out, summary
