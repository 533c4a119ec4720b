"""docs/configuration.md is generated from the config models and must match them (CI catches a stale page)."""

from __future__ import annotations

from pathlib import Path

import pytest

from icpslam.cli.main import main
from icpslam.config import Config
from icpslam.config_reference import REGENERATE, anchor, class_section, generate, iter_config_classes

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "configuration.md"


@pytest.fixture(scope="module")
def page_text() -> str:
    return generate()


def test_checked_in_page_matches_the_config_models(page_text: str) -> None:
    assert PAGE.is_file(), f"docs/configuration.md is missing: run `{REGENERATE}`"
    assert PAGE.read_text(encoding="utf-8") == page_text, f"docs/configuration.md is stale: run `{REGENERATE}`"


def test_every_config_model_and_field_has_a_row(page_text: str) -> None:
    classes = iter_config_classes()
    # every Config subclass of the package, found by importing its modules (the registration core's is one)
    from icpslam.registration import RegistrationConfig

    assert RegistrationConfig in classes
    assert all(issubclass(c, Config) and c is not Config for c in classes)
    for cls in classes:
        assert f'<a id="{anchor(cls)}"></a>' in page_text, cls
        section = class_section(cls)
        for row in cls.reference_table():
            line = next((ln for ln in section.splitlines() if ln.startswith(f"| `{row['name']}` |")), None)
            assert line is not None, f"{cls.__name__}.{row['name']} has no row"
            cells = [c.strip() for c in line.strip("|").split(" | ")]
            assert len(cells) == 6, line
            assert cells[3] == row["unit"] and cells[4] == row["bounds"], line
    assert len({anchor(c) for c in classes}) == len(classes), "two sections share an anchor"


def test_scalar_defaults_and_nested_overrides_are_the_models_values() -> None:
    from icpslam.registration import RegistrationConfig
    from icpslam.slam2d.frontend import FrontendConfig

    reg = class_section(RegistrationConfig)
    gate = RegistrationConfig().max_correspondence_distance
    assert f"| `max_correspondence_distance` | float | `{gate!r}` | m |" in reg
    # the front end's registration differs from RegistrationConfig's defaults: only the differences are listed
    front = FrontendConfig().registration
    assert front.max_correspondence_distance != gate
    row = next(ln for ln in class_section(FrontendConfig).splitlines() if ln.startswith("| `registration` |"))
    assert f"`max_correspondence_distance={front.max_correspondence_distance!r}`" in row
    assert "`workers=" not in row  # equal to RegistrationConfig's own default, so not repeated


def test_cli_writes_and_checks_the_page(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    page = tmp_path / "configuration.md"
    page.write_text("# stale\n")
    assert main(["config", "reference", "--check", "--out", str(page)]) == 1
    assert "out of date" in capsys.readouterr().err
    assert main(["config", "reference", "--out", str(page)]) == 0
    assert main(["config", "reference", "--check", "--out", str(page)]) == 0
    assert page.read_text(encoding="utf-8") == generate()
