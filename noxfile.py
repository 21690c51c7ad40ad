"""Developer sessions: ``nox -s tests`` (the CI command), ``nox -s lint``, ``nox -s typecheck``."""

import nox

nox.options.sessions = ["tests"]
nox.options.reuse_existing_virtualenvs = True


@nox.session
def tests(session: nox.Session) -> None:
    """Install motorbench with its test extras and run the test suite; the install must have built the compiled
    kernels (MOTORBENCH_REQUIRE_KERNEL: tests/test_kernels.py fails without one instead of skipping)."""
    session.install("-e", ".[test]")
    session.run("pytest", "-q", *session.posargs, env={"MOTORBENCH_REQUIRE_KERNEL": "1"})


@nox.session
def lint(session: nox.Session) -> None:
    """Static style checks with ruff."""
    session.install("ruff")
    session.run("ruff", "check", "motorbench", "tests", "benchmarks", "docs/studies", "noxfile.py")


@nox.session
def typecheck(session: nox.Session) -> None:
    """Static type checks with mypy."""
    session.install("-e", ".", "mypy", "types-PyYAML")
    session.run("mypy", "motorbench")
