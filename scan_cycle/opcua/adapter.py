"""OPC UA adapter: the block's process I/O through an OPC UA client (asyncua's sync wrapper).

Each scan is one Read request of pv (with sp and step, when configured) and one Write
request of cv, as a PLC's I/O image would be. In lockstep the plant steps once per cv
write and counts it on the step node: ``read`` repeats the Read until the step count has
reached the writes made (or ``timeout`` has passed: a late scan, not fresh), so pv comes
from the same Read as the step count it belongs to. In real time a scan is fresh when the
step count moved since the last one (every good pv without a step node).

Faults, as the block's abort needs them: a pv whose status is not Good is not fresh (held
scans; too many in a row are the block's stale_input); a lost connection, a request
without answer within ``request_timeout``, a refused write or a value of the wrong type raise
ProcessFault (the stepped loop ends the test with io_fault), kept in ``counters.fault``.
The client writes cv and the status node only: any other node is refused before a request
goes out (WriteRefused).
"""

import contextlib
import time
from dataclasses import dataclass

from scan_cycle.opcua.settings import STATUS_DONE, OpcUaConfig
from scan_cycle.stepped import ProcessFault

POLL_S = 0.0005  # lockstep: pause between two Reads that still lack the step [s]
CONNECT_RETRY_S = 0.2  # pause between two connection attempts [s]
NUMBER_TYPES = ("Float", "Double", "SByte", "Byte", "Int16", "UInt16", "Int32", "UInt32",
                "Int64", "UInt64")


class OpcUaError(RuntimeError):
    """No session could be opened, or the server's nodes do not fit; one line for the user."""


class OpcUaUnavailable(OpcUaError):
    """asyncua is not installed."""


class WriteRefused(RuntimeError):
    """A write to a node the configuration does not let the client write."""


def require_asyncua():
    """(ua, sync Client), or OpcUaUnavailable naming the extra."""
    try:
        from asyncua import ua
        from asyncua.sync import Client
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise OpcUaUnavailable(
            f"the OPC UA path needs the 'opcua' extra: pip install 'relay-autotuner[opcua]' "
            f"({exc})") from None
    return ua, Client


def quiet_asyncua() -> None:
    """asyncua's own log lines stay out of the output (the commands report in one line)."""
    import logging

    for name in ("asyncua", "asyncio"):
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)


@dataclass
class OpcUaCounters:
    """What the client saw on the server, and the fault that ended its run."""

    reads: int = 0  # Read requests
    writes: int = 0  # cv values written
    bad_status: int = 0  # scans whose pv (or step) was not Good: not fresh
    late_steps: int = 0  # lockstep: scans whose step count did not come within the timeout
    stale_scans: int = 0  # scans without a fresh measurement
    fault: str | None = None  # the I/O error that ended the run (io_fault)
    status_error: str | None = None  # why the status node could not be written at the end


def _io_errors(ua):
    from asyncua.sync import ThreadLoopNotRunning

    return (ua.UaError, OSError, TimeoutError, ThreadLoopNotRunning)


def _uri_of(cert_path: str) -> str | None:
    """The application URI in a certificate's subject alternative names, if any."""
    from cryptography import x509

    data = open(cert_path, "rb").read()
    cert = (x509.load_pem_x509_certificate(data) if data.startswith(b"-----")
            else x509.load_der_x509_certificate(data))
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName)
    except x509.ExtensionNotFound:
        return None
    uris = san.value.get_values_for_type(x509.UniformResourceIdentifier)
    return uris[0] if uris else None


class OpcUaProcessIO:
    """ProcessIO over an OPC UA session with the server of ``settings.endpoint``.
    ``connect(wait_s)`` opens it (retrying while the server is not up), then ``read`` and
    ``write`` run once per scan; ``close`` ends the session. ``sp`` is the setpoint of the
    last read (None without an sp node)."""

    def __init__(self, settings: OpcUaConfig, lockstep: bool = True):
        self.ua, self._client_cls = require_asyncua()
        self.settings = settings
        self.lockstep = lockstep
        self.timeout_s = settings.timeout
        self.counters = OpcUaCounters()
        self.client = None
        self.sp = None
        self._errors = _io_errors(self.ua)
        self.step0 = 0  # the step count when the session opened
        self._last_step = None
        self._y = float("nan")

    # --- the session ---------------------------------------------------------------------

    def connect(self, wait_s: float) -> None:
        """Open the session within wait_s [s] (OpcUaError), check the nodes, read the step."""
        quiet_asyncua()
        deadline = time.monotonic() + wait_s
        while True:
            client = self._new_client()
            try:
                client.connect()
                break
            except (ConnectionError, TimeoutError) as exc:
                self._drop(client)
                if time.monotonic() + CONNECT_RETRY_S > deadline:
                    raise OpcUaError(f"no OPC UA server answered at {self.settings.endpoint} "
                                     f"within {wait_s:g} s ({_text(exc)})") from None
                time.sleep(CONNECT_RETRY_S)
            except self._errors as exc:
                self._drop(client)
                raise OpcUaError(f"cannot open a session at {self.settings.endpoint}: "
                                 f"{_text(exc)}") from None
        self.client = client
        try:
            self._resolve()
        except (OpcUaError, ProcessFault, *self._errors) as exc:
            self.close()
            if isinstance(exc, OpcUaError):
                raise
            raise OpcUaError(f"{self.settings.endpoint}: {_text(exc)}") from None

    def _new_client(self):
        s = self.settings
        client = self._client_cls(s.endpoint, timeout=s.request_timeout)
        if s.user:
            client.set_user(s.user)
            client.set_password(s.password)
        if s.secure:
            from asyncua.crypto import security_policies

            uri = _uri_of(s.certificate)
            if uri:
                client.application_uri = uri
            policy = getattr(security_policies, f"SecurityPolicy{s.security_policy}")
            client.set_security(policy, s.certificate, s.private_key,
                                server_certificate=s.server_certificate or None,
                                mode=getattr(self.ua.MessageSecurityMode, s.security_mode))
        return client

    def _drop(self, client) -> None:
        """End a client's session, socket and thread loop (also after a failed connect)."""
        with contextlib.suppress(Exception):  # a half-open or lost session: nothing to close
            client.disconnect()

    def _resolve(self) -> None:
        """The nodes of the settings; cv's data type (Double or Float) for its writes."""
        s, ua = self.settings, self.ua
        node = self.client.get_node
        try:
            self._pv = node(s.pv)
            self._cv = node(s.cv)
            self._sp = node(s.sp) if s.sp else None
            self._step = node(s.step) if s.step else None
            self._status = node(s.status) if s.status else None
        except (ValueError, ua.UaError) as exc:
            raise OpcUaError(f"[opcua] not a node id: {_text(exc)}") from None
        self._reads = [n for n in (self._pv, self._sp, self._step) if n is not None]
        self._writable = {n.nodeid for n in (self._cv, self._status) if n is not None}
        dtype = self._cv.read_data_type()
        types = {ua.NodeId(ua.ObjectIds.Double): ua.VariantType.Double,
                 ua.NodeId(ua.ObjectIds.Float): ua.VariantType.Float}
        if dtype not in types:
            raise OpcUaError(f"cv node {s.cv} is not of type Double or Float ({dtype})")
        self._cv_type = types[dtype]
        values = self.client.read_attributes(self._reads)
        for n, dv in zip(self._reads, values, strict=True):
            if not dv.StatusCode.is_good():
                raise OpcUaError(f"node {n.nodeid.to_string()} cannot be read: "
                                 f"{dv.StatusCode.name}")
        if self._step is not None:
            self.step0 = self._step_of(values[-1])
            self._last_step = self.step0

    def close(self) -> None:
        if self.client is not None:
            client, self.client = self.client, None
            self._drop(client)

    # --- one scan --------------------------------------------------------------------------

    def read(self) -> tuple[float, bool]:
        """(pv, fresh). Lockstep: the Read is repeated until the step count has reached the
        writes made (deadline ``timeout`` after the read began)."""
        deadline = time.monotonic() + self.timeout_s
        expected = self.step0 + self.counters.writes
        while True:
            values = self._read_values()
            step = self._step_of(values[-1]) if self._step is not None else None
            if not (self.lockstep and step is not None and step < expected):
                break
            if time.monotonic() >= deadline:
                self.counters.late_steps += 1
                step = None
                break
            time.sleep(POLL_S)
        fresh = self._take(values, step)
        if not fresh:
            self.counters.stale_scans += 1
        return self._y, fresh

    def _take(self, values, step) -> bool:
        """Take pv (and sp) of a Read; whether it is a fresh measurement."""
        pv = values[0]
        if self._sp is not None:
            if values[1].StatusCode.is_good():
                self.sp = self._number(self.settings.sp, values[1])
        if not pv.StatusCode.is_good() or (self._step is not None and step is None):
            self.counters.bad_status += not pv.StatusCode.is_good()
            return False
        y = self._number(self.settings.pv, pv)
        moved = step is None or step != self._last_step
        if self._step is not None:
            self._last_step = step
        if self.lockstep or moved:
            self._y = y
            return True
        return False

    def _read_values(self):
        try:
            values = self.client.read_attributes(self._reads)
        except self._errors as exc:
            raise self._fault("read", exc) from None
        self.counters.reads += 1
        return values

    def _step_of(self, dv) -> int | None:
        """The step count of a DataValue (None when not Good); an integer or a fault."""
        if not dv.StatusCode.is_good():
            return None
        v = dv.Value.Value
        if isinstance(v, bool) or not isinstance(v, int):
            raise self._type_fault(self.settings.step, dv, "an integer")
        return v

    def _number(self, name: str, dv) -> float:
        if dv.Value is None or dv.Value.is_array or dv.Value.VariantType.name not in NUMBER_TYPES:
            raise self._type_fault(name, dv, "a number")
        return float(dv.Value.Value)

    def write(self, cv: float) -> None:
        self.write_value(self.settings.cv, float(cv))
        self.counters.writes += 1

    def send_status(self, result) -> None:
        """The block's error id on the status node once the test has ended (-1: done); a
        write that fails then is kept in ``counters.status_error``, not a fault of the test."""
        if self._status is None:
            return
        code = STATUS_DONE if result.status == "done" else (
            result.error["code"] if result.error else 0)
        try:
            self._write(self.settings.status, int(code))
        except self._errors as exc:
            self.counters.status_error = _text(exc)

    def write_value(self, node_id: str, value) -> None:
        """Write value to node_id: cv (as its data type) or the status node (Int32) only;
        any other node is WriteRefused, a failed write a ProcessFault."""
        try:
            self._write(node_id, value)
        except self._errors as exc:
            raise self._fault("write", exc) from None

    def _write(self, node_id: str, value) -> None:
        ua = self.ua
        nodeid = ua.NodeId.from_string(node_id)
        if nodeid not in self._writable:
            raise WriteRefused(f"the client writes only cv and status, not {node_id}")
        vtype = self._cv_type if nodeid == self._cv.nodeid else ua.VariantType.Int32
        self.client.write_values([self.client.get_node(nodeid)],
                                 [ua.DataValue(ua.Variant(value, vtype))])

    # --- faults ----------------------------------------------------------------------------

    def _type_fault(self, name: str, dv, wanted: str) -> ProcessFault:
        got = "nothing" if dv.Value is None else dv.Value.VariantType.name
        if dv.Value is not None and dv.Value.is_array:
            got = f"an array of {got}"
        return self._keep(f"io_fault: node {name} holds {got}, not {wanted}")

    def _fault(self, what: str, exc: Exception) -> ProcessFault:
        return self._keep(f"io_fault: the OPC UA {what} failed ({_text(exc)})")

    def _keep(self, text: str) -> ProcessFault:
        """The ProcessFault of text; the first one is kept in the counters."""
        if self.counters.fault is None:
            self.counters.fault = text
        return ProcessFault(self.counters.fault)


def _text(exc: Exception) -> str:
    text = " ".join(str(exc).split())
    if isinstance(exc, TimeoutError) and not text:
        return "no answer within the timeout"
    return text or type(exc).__name__
