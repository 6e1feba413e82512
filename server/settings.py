"""Server settings from pydantic-settings: environment variables ``EXOSTRIDE_*``, overridden by CLI flags."""

from __future__ import annotations

import ipaddress
from pathlib import Path

import platformdirs
from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from hardware.safety import MAX_LOOP_STALL_S, SafetyLimits
from hardware.torque_command import DEVICE_LIMIT_NM


class Limits(BaseSettings):
    """Bounds the API enforces on anything that affects actuation (``EXOSTRIDE_LIMITS__*``)."""

    gain_fraction_max: float = Field(0.40, gt=0.0, le=1.0)
    gain_fraction_default: float = Field(0.20, ge=0.0, le=1.0)
    device_max_torque_nm: float = Field(DEVICE_LIMIT_NM, gt=0.0, le=DEVICE_LIMIT_NM)
    dashboard_heartbeat_timeout_s: float = Field(3.0, gt=0.0)
    # Loop overrun thresholds (docs/safety.md); both stay below the MCU's 50 ms command timeout.
    loop_max_lateness_s: float = Field(SafetyLimits.max_lateness_s, ge=0.01, le=MAX_LOOP_STALL_S)
    loop_max_compute_s: float = Field(SafetyLimits.max_compute_s, ge=0.005, le=MAX_LOOP_STALL_S)


class Settings(BaseSettings):
    """Where data lives, where the server listens and which CAN bus the loop drives."""

    model_config = SettingsConfigDict(env_prefix="EXOSTRIDE_", env_nested_delimiter="__", extra="ignore")

    data_dir: Path = Field(default_factory=lambda: Path(platformdirs.user_data_dir("exostride")))
    db_url: str = ""
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    can_interface: str = "virtual"
    can_channel: str = "exostride"
    # Simulated sessions run in real time unless a test asks for faster-than-real-time loops.
    realtime: bool = True
    # The loop zeroes torque and exits when the server's heartbeat is older than this.
    loop_heartbeat_timeout_s: float = Field(0.5, gt=0.0, le=5.0)
    token_lifetime_s: float = Field(12 * 3600.0, gt=0.0)
    # Serve the cookie with the Secure flag (behind a TLS-terminating proxy).
    cookie_secure: bool = False
    # Served over HTTPS by `serve --tls`: Secure cookies and Strict-Transport-Security.
    https: bool = False
    # Request bodies are capped before they are read (413); uploads get the larger cap.
    max_body_bytes: int = Field(1024 * 1024, ge=1024)
    max_upload_bytes: int = Field(64 * 1024 * 1024, ge=1024)
    # An uploaded gzip file may inflate to at most this much; it is decompressed in steps and refused (413) beyond.
    max_upload_decompressed_bytes: int = Field(128 * 1024 * 1024, ge=1024)
    # Reverse proxies whose X-Forwarded-For names the client (IP addresses or networks such as
    # "10.0.0.0/8"); default none: the peer's address is the client's, whatever headers it sends.
    trusted_proxies: list[str] = Field(default_factory=list)
    # Origins other than the server's own that may send state-changing requests (scheme://host[:port]).
    allowed_origins: list[str] = Field(default_factory=list)
    # Login throttle per client address and per account: after this many failures in a row, each
    # further failure doubles a lockout starting at `login_backoff_base_s`, up to `login_backoff_max_s`.
    login_free_failures: int = Field(5, ge=1, le=100)
    login_backoff_base_s: float = Field(1.0, gt=0.0, le=60.0)
    login_backoff_max_s: float = Field(60.0, gt=0.0, le=3600.0)
    limits: Limits = Field(default_factory=Limits)

    @model_validator(mode="after")
    def _check_edge(self) -> Settings:
        if self.login_backoff_max_s < self.login_backoff_base_s:
            raise ValueError("login_backoff_max_s must be >= login_backoff_base_s")
        for proxy in self.trusted_proxies:
            try:
                ipaddress.ip_network(proxy, strict=False)
            except ValueError:
                raise ValueError(f"trusted_proxies entry {proxy!r} is not an IP address or network") from None
        for origin in self.allowed_origins:
            scheme, sep, rest = origin.partition("://")
            if scheme not in ("http", "https") or not sep or not rest or "/" in rest:
                raise ValueError(f"allowed_origins entry {origin!r} must look like https://host[:port]")
        return self

    @model_validator(mode="after")
    def _default_db_url(self) -> Settings:
        if not self.db_url:
            self.db_url = f"sqlite:///{self.data_dir / 'exostride.db'}"
        return self

    @property
    def secure_cookies(self) -> bool:
        """Whether the session cookie carries the Secure flag (HTTPS here or in front of us)."""
        return self.cookie_secure or self.https

    @property
    def models_dir(self) -> Path:
        """Registered model artifacts (``*.npz``) beside the shipped default."""
        return self.data_dir / "models"

    def ensure_data_dir(self) -> None:
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.models_dir.mkdir(parents=True, exist_ok=True)
