"""Settings from the environment (services.protocol.config.EnvSettings): each field from
MRCF_<NAME>, keyword arguments over the environment, and a bad value named by its
variable."""

from __future__ import annotations

from pathlib import Path

import pytest

from mission_commander.config import CommanderSettings
from netem.main import InjectorLimits
from services.protocol.config import DeploymentSettings, SettingsError


def test_each_field_comes_from_its_variable(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MRCF_ZENOH_LEASE_MS", "1500")
    monkeypatch.setenv("MRCF_DATA_DIR", "/tmp/elsewhere")
    monkeypatch.setenv("MRCF_TICK_S", "0.25")
    s = DeploymentSettings()
    assert (s.zenoh_lease_ms, s.data_dir, s.tick_s) == (1500, Path("/tmp/elsewhere"), 0.25)
    assert DeploymentSettings().api_token == ""  # unset: the default


def test_a_keyword_argument_wins_over_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MRCF_ZENOH_LEASE_MS", "1500")
    assert DeploymentSettings(zenoh_lease_ms=700).zenoh_lease_ms == 700


def test_a_bad_value_is_named_by_its_variable(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MRCF_ZENOH_LEASE_MS", "10")
    with pytest.raises(SettingsError, match=r"^MRCF_ZENOH_LEASE_MS: .*greater than or equal"):
        DeploymentSettings()
    with pytest.raises(SettingsError, match=r"^zenoh_lease_ms: "):  # given, not from the env
        DeploymentSettings(zenoh_lease_ms=10)
    monkeypatch.setenv("MRCF_ZENOH_LEASE_MS", "1500")
    monkeypatch.setenv("MRCF_RETRY_MAX_S", "0.05")  # a rule across fields says its variables
    with pytest.raises(SettingsError, match=r"MRCF_RETRY_MAX_S .* must be >= MRCF_RETRY_INITIAL_S"):
        CommanderSettings()


def test_a_service_of_its_own_prefix_reads_only_its_variables(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("MRCF_FAULTS_MAX_BODY_BYTES", "2048")
    monkeypatch.setenv("MRCF_MAX_BODY_BYTES", "4096")  # the commander's, not the injector's
    assert InjectorLimits().max_body_bytes == 2048
    assert CommanderSettings().max_body_bytes == 4096
