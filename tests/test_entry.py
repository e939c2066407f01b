"""The console script's own start: a Ctrl-C while the application loads ends as one line."""

from __future__ import annotations

import pytest

from ncs.cli.entry import _caused_by_ctrl_c


def _chained(outer: BaseException, inner: BaseException, explicit: bool) -> BaseException:
    try:
        try:
            raise inner
        except BaseException as caught:
            if explicit:
                raise outer from caught
            raise outer  # noqa: B904 - the implicit chain (__context__) is what is tested
    except BaseException as result:
        return result


@pytest.mark.parametrize(("exc", "expected"), [
    (KeyboardInterrupt(), True),
    (_chained(RuntimeError("import cut short"), KeyboardInterrupt(), explicit=False), True),
    (_chained(RuntimeError("wrapped"), KeyboardInterrupt(), explicit=True), True),
    (_chained(ImportError("x"), _chained(RuntimeError("y"), KeyboardInterrupt(), False), True), True),
    (ValueError("a bug"), False),
    (_chained(RuntimeError("a bug"), ValueError("its cause"), explicit=False), False),
])
def test_an_error_that_a_ctrl_c_caused_is_told_from_any_other(exc: BaseException, expected: bool) -> None:
    assert _caused_by_ctrl_c(exc) is expected


def test_a_ctrl_c_while_the_command_tree_is_built_is_one_line(monkeypatch, capsys) -> None:
    from ncs.cli import app

    def interrupted() -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(app, "click_command", interrupted)
    with pytest.raises(SystemExit) as ended:
        app.main(["ls"])
    assert ended.value.code == 130
    assert capsys.readouterr().err == "error: interrupted by signal 2 (SIGINT, Ctrl-C)\n"
