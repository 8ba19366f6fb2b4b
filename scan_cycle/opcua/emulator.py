"""Plant emulator as an OPC UA server (asyncua, asyncio): the configured plant on nodes.

Nodes, in the namespace of index 2 under Objects/Plant: ``pv`` (Double, read), ``sp``
(Double, read: the config's setpoint), ``step`` (UInt32, read: the index k of the pv
shown), ``cv`` (Double, written by the controller) and ``status`` (Int32, written by the
controller once the test has ended: the emulator stops on it). pv and step are served
from one snapshot, so a Read of both never sees a pv of another step.

Lockstep clock: one plant step per cv write, in the Write request itself (the Write's
answer comes after pv and step moved on), or ``latency_s`` later. Real-time clock: from the
first cv write on (the plant rests at its operating point until then), the plant steps at
its own period on the newest cv. Faults: those of scan_cycle.emulated_plant (a
dropped measurement leaves pv and step as they were; ``stop_after`` shuts the server down:
a lost connection for the client), and from a step on a pv whose status is Bad or whose
value is a String.

Security: the [opcua] policy and mode are the only endpoint offered (server certificate and
key from the config); a client certificate named in the config is the only one trusted; a
user named there is the only identity admitted (else anonymous clients only).
"""

import asyncio
import hmac
import threading
import time

from scan_cycle.emulated_plant import EmulatedPlant
from scan_cycle.opcua.adapter import quiet_asyncua, require_asyncua
from scan_cycle.opcua.settings import OpcUaConfig

NAMESPACE = "urn:relay-autotuner:plant"
APPLICATION_URI = "urn:relay-autotuner:plant-emulator"
TICK_S = 0.02  # how often the serving loop checks its end conditions [s]
FIRST_WRITE_S = 120.0  # lockstep: the longest wait for the controller's first cv write [s]


class OpcUaPlantEmulator:
    """Serve ``sim`` at ``endpoint`` until the controller's status, no cv write for
    timeout_s [s] (first_wait_s [s] for the first one), the stop fault, or ``stop()``; in
    real time the plant steps max_steps at most. ``ended`` says why it stopped; ``ready``
    is set once the server listens."""

    def __init__(self, sim: EmulatedPlant, settings: OpcUaConfig, endpoint: str,
                 setpoint: float, bad_status_after: int | None = None,
                 wrong_type_after: int | None = None):
        self.ua, _ = require_asyncua()
        self.sim = sim
        self.settings = settings
        self.endpoint = endpoint
        self.setpoint = setpoint
        self.bad_status_after = bad_status_after
        self.wrong_type_after = wrong_type_after
        self.ready = threading.Event()
        self.ended = None  # status, timeout, stop, stopped, fault
        self.fault = None  # why the server could not start or serve
        self.status = None  # the value the controller wrote to the status node
        self.writes = 0
        self._stop = threading.Event()
        self._snapshot = None  # (pv DataValue, step DataValue)
        self._u = sim.u_last
        self._last_write = None
        self._clock = None  # real time: the thread that steps the plant at its period
        self.clock_timing = None  # real time: the plant clock's Timing once it has ended

    @property
    def k(self) -> int:
        return self.sim.k

    def stop(self) -> None:
        """End serving from another thread."""
        self._stop.set()

    def run(self, max_steps: int, timeout_s: float, realtime: bool = False,
            period: float | None = None, first_wait_s: float = FIRST_WRITE_S) -> None:
        """Serve until one of the end conditions (blocks); see the class."""
        quiet_asyncua()
        self.sim.warm_up()  # before the first Read
        try:
            asyncio.run(self._serve(max_steps, (first_wait_s, timeout_s), realtime, period))
        except OSError as exc:  # the port is taken, the host is not ours
            self.fault = f"cannot listen at {self.endpoint}: {exc.strerror or exc}"
            self.ended = "fault"
        finally:
            self.ready.set()  # a waiter also wakes when the server could not start

    # --- the measurement ---------------------------------------------------------------------

    def _measure(self, droppable: bool = True):
        """The snapshot (pv, step) of y[k] and k, or None when this measurement is dropped."""
        ua, k = self.ua, self.sim.k
        y = self.sim.output()
        if droppable and self.sim.dropped():
            return None
        if self.wrong_type_after is not None and k >= self.wrong_type_after:
            pv = ua.DataValue(ua.Variant(f"{y:g}", ua.VariantType.String))
        elif self.bad_status_after is not None and k >= self.bad_status_after:
            pv = ua.DataValue(ua.Variant(y, ua.VariantType.Double),
                              StatusCode=ua.StatusCode(ua.StatusCodes.BadSensorFailure))
        else:
            pv = ua.DataValue(ua.Variant(y, ua.VariantType.Double))
        return pv, ua.DataValue(ua.Variant(k, ua.VariantType.UInt32))

    def _show(self, snapshot) -> None:
        """Put a measurement on the nodes (one assignment: a Read sees all of it or none)."""
        if snapshot is not None:
            self._snapshot = snapshot

    def _serve_snapshot(self, index: int):
        return lambda _nodeid, _attr: self._snapshot[index]

    def _step(self, u: float, loop) -> None:
        """One plant step on u, its measurement now or latency_s later."""
        if self.sim.stopped:
            return
        self.sim.step(u)
        snapshot = self._measure()
        if self.sim.latency_s > 0.0:
            loop.call_later(self.sim.latency_s, self._show, snapshot)
        else:
            self._show(snapshot)

    # --- the server --------------------------------------------------------------------------

    async def _serve(self, max_steps, timeouts, realtime, period) -> None:
        from asyncua import Server

        ua = self.ua
        server = Server(user_manager=_OneUser(self.settings) if self.settings.user else None)
        await server.init()
        server.set_endpoint(self.endpoint)
        server.set_server_name("relay-autotuner plant emulator")
        server.disable_clock()  # no CurrentTime task: the server stops at once
        await self._secure(server)
        idx = await server.register_namespace(NAMESPACE)
        plant = await server.nodes.objects.add_object(idx, "Plant")

        async def variable(name, value, vtype):
            return await plant.add_variable(ua.NodeId(name, idx), name, ua.Variant(value, vtype))

        self._show(self._measure(droppable=False))  # y[0]: what the nodes start with
        pv = await variable("pv", self._snapshot[0].Value.Value, ua.VariantType.Double)
        step = await variable("step", 0, ua.VariantType.UInt32)
        await variable("sp", self.setpoint, ua.VariantType.Double)
        cv = await variable("cv", self._u, ua.VariantType.Double)
        status = await variable("status", 0, ua.VariantType.Int32)
        for node in (cv, status):
            await node.set_writable()
        aspace = server.iserver.aspace
        aspace.set_attribute_value_callback(pv.nodeid, ua.AttributeIds.Value,
                                            self._serve_snapshot(0))
        aspace.set_attribute_value_callback(step.nodeid, ua.AttributeIds.Value,
                                            self._serve_snapshot(1))
        loop = asyncio.get_running_loop()

        async def on_cv(_handle, dv):
            self._u = float(dv.Value.Value)
            self.writes += 1
            self._last_write = time.monotonic()
            if not realtime:
                self._step(self._u, loop)
            elif self._clock is None:  # the plant, at rest until now, runs from here on
                self._clock = threading.Thread(target=self._run_clock,
                                               args=(period, max_steps), daemon=True)
                self._clock.start()

        async def on_status(_handle, dv):
            self.status = int(dv.Value.Value)

        aspace.add_datachange_callback(cv.nodeid, ua.AttributeIds.Value, on_cv)
        aspace.add_datachange_callback(status.nodeid, ua.AttributeIds.Value, on_status)
        async with server:
            self.ready.set()
            self.ended = await self._wait_end(timeouts)
            self._stop.set()
            if self._clock is not None:
                self._clock.join(5.0)

    async def _wait_end(self, timeouts) -> str:
        started = time.monotonic()
        while True:
            await asyncio.sleep(TICK_S)
            if self.status is not None:
                return "status"
            if self.sim.stopped:
                return "stop"
            if self._stop.is_set():
                return "stopped"
            first = self._last_write is None
            last = started if first else self._last_write
            if time.monotonic() - last > timeouts[not first]:
                return "timeout"

    def _run_clock(self, period: float, max_steps: int) -> None:
        """Real time: the plant steps at its period on the newest cv (another thread; the
        snapshot is replaced whole, so a Read sees one step's pv and step)."""
        from scan_cycle.realtime import run_fixed_period

        def tick(_k):
            if not self.sim.stopped:
                self.sim.step(self._u)
                self._show(self._measure())

        self.clock_timing = run_fixed_period(tick, period, max_steps, stop=self._stop.is_set)

    async def _secure(self, server) -> None:
        """The one security policy and mode of the settings; the client certificate pinned."""
        ua, s = self.ua, self.settings
        if not s.secure:
            server.set_security_policy([ua.SecurityPolicyType.NoSecurity])
        else:
            from scan_cycle.opcua.adapter import _uri_of

            policy = getattr(ua.SecurityPolicyType, f"{s.security_policy}_{s.security_mode}")
            server.set_security_policy([policy])
            await server.load_certificate(s.server_certificate)
            await server.load_private_key(s.server_private_key)
            await server.set_application_uri(_uri_of(s.server_certificate) or APPLICATION_URI)
            trusted = _der(s.certificate)

            async def validate(cert, _app):
                from asyncua.common.utils import ServiceError
                from asyncua.crypto.uacrypto import der_from_x509

                if der_from_x509(cert) != trusted:
                    raise ServiceError(ua.StatusCodes.BadCertificateUntrusted)

            server.set_certificate_validator(validate)
        tokens = [ua.UserNameIdentityToken] if s.user else [ua.AnonymousIdentityToken]
        server.set_identity_tokens(tokens)


def _der(path: str) -> bytes:
    """A certificate file's DER bytes (PEM or DER on disk)."""
    from cryptography import x509
    from cryptography.hazmat.primitives.serialization import Encoding

    data = open(path, "rb").read()
    if data.startswith(b"-----"):
        return x509.load_pem_x509_certificate(data).public_bytes(Encoding.DER)
    return data


class _OneUser:
    """Admits the configured user with its password only (compared in constant time)."""

    def __init__(self, settings: OpcUaConfig):
        self._user = settings.user.encode()
        self._password = settings.password.encode()

    def get_user(self, iserver, username=None, password=None, certificate=None):
        from asyncua.crypto.permission_rules import User, UserRole

        if username is None or password is None:
            return None
        pw = password if isinstance(password, bytes) else str(password).encode()
        if hmac.compare_digest(username.encode(), self._user) and \
                hmac.compare_digest(pw, self._password):
            return User(role=UserRole.User, name=username)
        return None
