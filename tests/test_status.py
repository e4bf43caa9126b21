"""``python -m hrl_trpo.status``: its help, and what it lists for a search directory."""

from __future__ import annotations

import pytest

from hrl_trpo import status


def test_help_shows_the_whole_description(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        status.main(["--help"])
    assert stop.value.code == 0
    shown = " ".join(capsys.readouterr().out.split())
    for paragraph in (status.__doc__ or "").replace("``", "").split("\n\n"):
        assert " ".join(paragraph.split()) in shown
    assert "job by job, and the command that resumes it." in shown
