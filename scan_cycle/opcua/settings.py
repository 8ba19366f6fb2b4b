"""The ``[opcua]`` section of a config: where the OPC UA server is, its nodes, its security.

Keys (all optional; paths are relative to the config file's folder):

    endpoint            server URL, opc.tcp://HOST:PORT (default opc.tcp://127.0.0.1:4840);
                        the client connects to it, the plant emulator listens on it
    pv, cv              node ids of the measurement (read) and of the controller output
                        (written; the only node the client writes but status), defaults
                        "ns=2;s=pv" and "ns=2;s=cv"
    sp                  node id of the setpoint, read with pv each scan ("" = none: the
                        config's setpoint, the plant's gain times operating_point)
    step                node id of the plant's step count (UInt32): lockstep waits for it to
                        count each cv write; in real time a scan is fresh when it moved
                        ("" = none: real time only, every good pv is fresh); "ns=2;s=step"
    status              node id (Int32) the client writes once when the test has ended: the
                        block's error id, or -1 when it is done ("" = none); "ns=2;s=status"
    timeout             s: lockstep: longest wait for each scan's step count (default 1.0)
    request_timeout     s: longest wait for the answer to one request (default 4.0)
    security_policy     "None" or "Basic256Sha256" (default "None")
    security_mode       "None", "Sign" or "SignAndEncrypt" (default "SignAndEncrypt" with a
                        policy, "None" without)
    certificate         the client's certificate (DER or PEM), with a policy
    private_key         the client's private key (PEM), with a policy
    server_certificate  the server's certificate: the client trusts only it (without it, the
                        one the server presents); the emulator serves with it
    server_private_key  the emulator's private key (PEM), with a policy
    user, password      user name identity (password never printed nor written out); the
                        emulator then admits only this user
"""

from dataclasses import dataclass, field, fields
from pathlib import Path
from urllib.parse import urlsplit

DEFAULT_ENDPOINT = "opc.tcp://127.0.0.1:4840"
POLICIES = ("None", "Basic256Sha256")
MODES = ("None", "Sign", "SignAndEncrypt")
STATUS_DONE = -1  # written to the status node when the test is done (else the error id)
_PATHS = ("certificate", "private_key", "server_certificate", "server_private_key")


def _key(default, unit: str, doc: str, **bounds):
    """A key of the section: default, unit and meaning for docs/config.md (the values are
    checked by parse_opcua and check_opcua)."""
    return field(default=default, repr=unit != "secret",
                 metadata={"unit": "" if unit == "secret" else unit, "doc": doc,
                           "bounds": bounds})


@dataclass(frozen=True)
class OpcUaConfig:
    endpoint: str = _key(DEFAULT_ENDPOINT, "", "server URL opc.tcp://HOST:PORT: the client "
                         "connects to it, the plant emulator listens on it")
    pv: str = _key("ns=2;s=pv", "", "node id of the measurement (read each scan)")
    cv: str = _key("ns=2;s=cv", "", "node id of the controller output (the only node written "
                   "but status)")
    sp: str = _key("", "", "node id of the setpoint, read with pv (empty: the config's "
                   "setpoint)")
    step: str = _key("ns=2;s=step", "", "node id of the plant's step count (UInt32): lockstep "
                     "waits for it to count each cv write (empty: real time only)")
    status: str = _key("ns=2;s=status", "", "node id (Int32) written once at the end: the "
                       "error id, -1 when done (empty: none)")
    timeout: float = _key(1.0, "s", "lockstep: longest wait for each scan's step count",
                          above=0.0)
    request_timeout: float = _key(4.0, "s", "longest wait for the answer to one request",
                                  above=0.0)
    security_policy: str = _key("None", "", "security policy", choices=POLICIES)
    security_mode: str = _key("None", "", "message security (SignAndEncrypt by default with a "
                              "policy)", choices=MODES)
    certificate: str = _key("", "", "the client's certificate (DER or PEM; a path relative to "
                            "the config), with a policy")
    private_key: str = _key("", "", "the client's private key (PEM), with a policy")
    server_certificate: str = _key("", "", "the server's certificate: the client trusts only "
                                   "it; the emulator serves with it")
    server_private_key: str = _key("", "", "the emulator's private key (PEM), with a policy")
    user: str = _key("", "", "user name identity; the emulator then admits only this user")
    password: str = _key("", "secret", "the user's password (never printed nor written out)")

    @property
    def secure(self) -> bool:
        return self.security_policy != "None"


def parse_opcua(table: dict, base: Path, error) -> OpcUaConfig:
    """The [opcua] table as an OpcUaConfig; ``error(text)`` is the exception to raise."""
    allowed = {f.name for f in fields(OpcUaConfig)}
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise error(f"unknown key [opcua] {unknown[0]} (allowed: {', '.join(sorted(allowed))})")
    values = {}
    for key, value in table.items():
        if key in ("timeout", "request_timeout"):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
                raise error(f"[opcua] {key} must be a number of seconds > 0, got {value!r}")
            values[key] = float(value)
        elif not isinstance(value, str):
            raise error(f"[opcua] {key} must be a string")
        elif key in _PATHS and value:
            values[key] = str(base / value)
        else:
            values[key] = value
    if "security_mode" not in values and values.get("security_policy", "None") != "None":
        values["security_mode"] = "SignAndEncrypt"
    cfg = OpcUaConfig(**values)
    check_opcua(cfg, error)
    return cfg


def check_opcua(cfg: OpcUaConfig, error) -> None:
    """Raise error(text) unless the settings fit together (also after command-line flags)."""
    if not cfg.endpoint.startswith("opc.tcp://"):
        raise error(f"[opcua] endpoint must be an opc.tcp:// URL, got {cfg.endpoint!r}")
    try:
        port = urlsplit(cfg.endpoint).port
    except ValueError:  # not a number, or out of 0-65535
        port = 0
    if port == 0:
        raise error(f"[opcua] endpoint's port must be a number 1-65535, got {cfg.endpoint!r}")
    if cfg.security_policy not in POLICIES:
        raise error(f"[opcua] security_policy must be one of {', '.join(POLICIES)}")
    if cfg.security_mode not in MODES:
        raise error(f"[opcua] security_mode must be one of {', '.join(MODES)}")
    if (cfg.security_policy == "None") != (cfg.security_mode == "None"):
        raise error("[opcua] security_policy and security_mode are both None or neither")
    if cfg.secure and not (cfg.certificate and cfg.private_key):
        raise error("[opcua] a security policy needs certificate and private_key")
    if cfg.password and not cfg.user:
        raise error("[opcua] password needs user")
    if not (cfg.pv and cfg.cv):
        raise error("[opcua] pv and cv need node ids")
    reads = {cfg.pv, cfg.sp, cfg.step} - {""}
    if cfg.cv in reads or (cfg.status and cfg.status in reads | {cfg.cv}):
        raise error("[opcua] cv and status must be nodes of their own, not pv, sp or step")
