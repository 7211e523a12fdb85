"""HardwareBackend: the lifecycle every glove backend shares, its safe state and its last check.

Subclasses (mock, serial) implement the `_on_*`, `_read`, `_write` and `_send_safe` hooks; this
base runs the state machine, refuses commands beyond the capabilities, and turns any failure into
the documented safe state (all efforts zero, then ERROR) before raising HardwareError.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from abc import ABC, abstractmethod

from ..errors import HardwareError
from .types import Capabilities, Command, CommandMode, GloveState, Lifecycle

log = logging.getLogger(__name__)


class HardwareBackend(ABC):
    """A glove: UNCONFIGURED -> configure() -> INACTIVE -> activate() -> ACTIVE.

    ``deactivate()`` returns to INACTIVE (efforts zeroed), ``shutdown()`` ends in FINALIZED from any
    state. A failure of any hook, or ``emergency_stop()``, enters ERROR after commanding the safe
    state; ``recover()`` goes from ERROR back to UNCONFIGURED. As a context manager the backend is
    configured and activated on entry and released and shut down on exit.
    """

    #: True when time is simulated (the controller must not sleep between periods).
    simulated: bool = False

    def __init__(self) -> None:
        self._lifecycle = Lifecycle.UNCONFIGURED
        self._caps: Capabilities | None = None
        self._seq = 0
        self._error: str | None = None
        # Serialises what is *sent* to the device (commands and the safe command) so that an
        # emergency stop from the watchdog thread can never be overtaken by a normal command.
        self._tx_lock = threading.RLock()
        self.safe_state_count = 0

    # -- lifecycle ------------------------------------------------------------------------
    @property
    def lifecycle(self) -> Lifecycle:
        return self._lifecycle

    @property
    def error(self) -> str | None:
        """Why the backend is in ERROR (None otherwise)."""
        return self._error

    @property
    def capabilities(self) -> Capabilities:
        if self._caps is None:
            raise HardwareError(f"{type(self).__name__} has no capabilities before configure()")
        return self._caps

    @property
    def is_connected(self) -> bool:
        return self._lifecycle in (Lifecycle.INACTIVE, Lifecycle.ACTIVE)

    def configure(self) -> Capabilities:
        self._expect("configure", Lifecycle.UNCONFIGURED)
        try:
            caps = self._on_configure()
        except Exception as exc:  # noqa: BLE001 - every failure must land in the safe state
            self._fail(f"configure failed: {_describe(exc)}")
        if not isinstance(caps, Capabilities):
            self._fail(f"configure returned {type(caps).__name__}, expected Capabilities")
        self._caps = caps
        self._lifecycle = Lifecycle.INACTIVE
        return caps

    def activate(self) -> None:
        self._expect("activate", Lifecycle.INACTIVE)
        try:
            self._on_activate()
        except Exception as exc:  # noqa: BLE001
            self._fail(f"activate failed: {_describe(exc)}")
        self._lifecycle = Lifecycle.ACTIVE

    def deactivate(self) -> None:
        """Release every actuator and go back to INACTIVE."""
        self._expect("deactivate", Lifecycle.ACTIVE)
        try:
            with self._tx_lock:
                self._send_safe("deactivate")
            self._on_deactivate()
        except Exception as exc:  # noqa: BLE001
            self._fail(f"deactivate failed: {_describe(exc)}")
        self._lifecycle = Lifecycle.INACTIVE

    def shutdown(self) -> None:
        """Release (best effort) and close; always ends FINALIZED."""
        if self._lifecycle is Lifecycle.FINALIZED:
            return
        if self._lifecycle is Lifecycle.ACTIVE:
            self._safe_best_effort("shutdown")
        try:
            self._on_shutdown()
        except Exception as exc:  # noqa: BLE001 - closing must not raise past the safe state
            log.warning("%s: shutdown hook failed: %s", type(self).__name__, _describe(exc))
        self._lifecycle = Lifecycle.FINALIZED

    def recover(self) -> None:
        """ERROR -> UNCONFIGURED (closing whatever is left open); configure() again to reconnect."""
        self._expect("recover", Lifecycle.ERROR)
        try:
            self._on_shutdown()
        except Exception as exc:  # noqa: BLE001
            log.warning("%s: close during recover failed: %s", type(self).__name__, _describe(exc))
        self._error = None
        self._lifecycle = Lifecycle.UNCONFIGURED

    def __enter__(self) -> HardwareBackend:
        if self._lifecycle is Lifecycle.UNCONFIGURED:
            self.configure()
        if self._lifecycle is Lifecycle.INACTIVE:
            self.activate()
        return self

    def __exit__(self, *exc) -> None:
        if self._lifecycle is Lifecycle.ACTIVE:
            try:
                self.deactivate()
            except HardwareError as err:
                log.warning("%s", err)
        self.shutdown()

    # -- I/O ------------------------------------------------------------------------------
    def read(self) -> GloveState:
        """Return the glove's latest state; any failure enters the safe state and raises."""
        self._expect("read", Lifecycle.ACTIVE, Lifecycle.INACTIVE)
        try:
            state = self._read()
        except Exception as exc:  # noqa: BLE001
            if self._lifecycle is Lifecycle.ERROR:  # e.g. the watchdog stopped us meanwhile
                raise HardwareError(f"{type(self).__name__} is in ERROR: {self._error}") from None
            self._fail(f"read failed: {_describe(exc)}")
        if self._lifecycle is Lifecycle.ERROR:
            raise HardwareError(f"{type(self).__name__} is in ERROR: {self._error}")
        if len(state.efforts) != self.capabilities.n_actuators:
            self._fail(
                f"read returned {len(state.efforts)} efforts, the backend has "
                f"{self.capabilities.n_actuators} actuators"
            )
        return state

    def write(self, command: Command) -> Command:
        """Send a command after checking it against the capabilities; returns it with its seq.

        A command beyond the limits is refused here (the controller's clamp should have made that
        impossible, so this is a bug on the caller's side): the glove is put in the safe state.
        """
        self._expect("write", Lifecycle.ACTIVE)
        problem = check_command(command, self.capabilities)
        if problem:
            self._fail(f"command refused: {problem}")
        with self._tx_lock:
            if self._lifecycle is not Lifecycle.ACTIVE:  # an emergency stop got in first
                raise HardwareError(
                    f"{type(self).__name__} is in {self._lifecycle.value}: {self._error}"
                )
            self._seq = (self._seq + 1) & 0xFFFF
            sent = Command(command.mode, command.targets, command.phase, self._seq)
            try:
                self._write(sent)
            except Exception as exc:  # noqa: BLE001
                self._fail(f"write failed: {_describe(exc)}")
        return sent

    def emergency_stop(self, reason: str) -> None:
        """Command the safe state now (thread-safe; used by the watchdog) and enter ERROR."""
        if self._lifecycle in (Lifecycle.FINALIZED, Lifecycle.UNCONFIGURED):
            return
        self._fail(f"emergency stop: {reason}", raise_error=False)

    def now(self) -> float:
        """The backend's clock in seconds (simulated time for a simulated backend)."""
        return time.monotonic()

    # -- internals ------------------------------------------------------------------------
    def _expect(self, action: str, *allowed: Lifecycle) -> None:
        if self._lifecycle not in allowed:
            why = f" ({self._error})" if self._error else ""
            raise HardwareError(
                f"cannot {action} {type(self).__name__} in state {self._lifecycle.value}{why}; "
                f"allowed in: {', '.join(s.value for s in allowed)}"
            )

    def _safe_best_effort(self, reason: str) -> bool:
        try:
            with self._tx_lock:
                self._send_safe(reason)
            return True
        except Exception as exc:  # noqa: BLE001 - the link may be gone; the device watchdog remains
            log.warning(
                "%s: could not send the safe command (%s): %s",
                type(self).__name__,
                reason,
                _describe(exc),
            )
            return False

    def _fail(self, reason: str, raise_error: bool = True):
        """The safe state: command zero effort (best effort), then ERROR, then raise."""
        first = self._lifecycle is not Lifecycle.ERROR
        if first:
            self._error = reason
            self._lifecycle = Lifecycle.ERROR  # set first: concurrent writes are refused from now
            self.safe_state_count += 1
            if self._caps is not None:
                self._safe_best_effort(reason)
            log.error("%s entered the safe state: %s", type(self).__name__, reason)
        if raise_error:
            raise HardwareError(
                f"{type(self).__name__}: {reason}; actuators released, backend in ERROR"
            )

    # -- hooks ----------------------------------------------------------------------------
    @abstractmethod
    def _on_configure(self) -> Capabilities: ...

    def _on_activate(self) -> None:
        return None

    def _on_deactivate(self) -> None:
        return None

    def _on_shutdown(self) -> None:
        return None

    @abstractmethod
    def _read(self) -> GloveState: ...

    @abstractmethod
    def _write(self, command: Command) -> None: ...

    @abstractmethod
    def _send_safe(self, reason: str) -> None:
        """Command every actuator to zero effort (release); must work from another thread."""


def check_command(command: Command, caps: Capabilities) -> str | None:
    """Why `command` may not be sent to a backend with `caps` (None when it may)."""
    if not isinstance(command, Command):
        return f"expected a Command, got {type(command).__name__}"
    if len(command.targets) != caps.n_actuators:
        return f"{len(command.targets)} targets for {caps.n_actuators} actuators"
    for spec, value in zip(caps.actuators, command.targets):
        if not math.isfinite(value):
            return f"actuator '{spec.name}' target is {value!r}"
        if command.mode is CommandMode.EFFORT and not 0.0 <= value <= spec.max_effort:
            return f"actuator '{spec.name}' effort {value:g} {spec.unit} outside [0, {spec.max_effort:g}]"
        if command.mode is CommandMode.POSITION and not spec.min_deg <= value <= spec.max_deg:
            return f"actuator '{spec.name}' angle {value:g} deg outside [{spec.min_deg:g}, {spec.max_deg:g}]"
    return None


def _describe(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    return text if isinstance(exc, HardwareError) else f"{type(exc).__name__}: {text}"
