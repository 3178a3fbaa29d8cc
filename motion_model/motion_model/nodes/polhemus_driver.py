"""The polhemus_driver lifecycle node: a Polhemus tracker's poses as PoseStamped topics.

A thin shell over :class:`motion_model.tracker.TrackerDevice`: configure opens the port and
runs the start-up sequence, activate starts continuous output and a reader thread, deactivate
stops both, cleanup closes the port.  Each record becomes a ``tracker/pose_<station>``
PoseStamped (sensor-data QoS, metres, stamped with the device time mapped to host time);
``/diagnostics`` reports rate, drops and errors per station and the recovery state, in every
lifecycle state (so a configure that fails says why).

With no lifecycle manager around, ``autostart:=true`` configures and activates on start (and
retries configure every second until the port opens).
"""

from __future__ import annotations

from dataclasses import replace
import logging
import threading
import time
from typing import Any

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from motion_model.nodes._common import declare_parameters, diagnostic_values, Param
from motion_model.nodes._spin import run_node
from motion_model.tracker import (
    DeviceError, DeviceSettings, DeviceState, TrackerDevice, TrackerError, update_rate_hz)
from motion_model.tracker.protocol import (
    max_stations, parse_hemisphere, parse_model, parse_output_format, parse_units)
from rcl_interfaces.msg import SetParametersResult
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.lifecycle import LifecycleNode, LifecyclePublisher, LifecycleState
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.qos import qos_profile_sensor_data

__all__ = ['PolhemusDriver', 'main']

# Parameters that shape the device: they take effect at the next configure.
_DEVICE_PARAMETERS = ('baud_rate', 'model', 'stations', 'units', 'hemisphere', 'output_format',
                      'reinit_wait_s')
_LATER = ' Takes effect at the next configure.'
PARAMETERS: tuple[Param, ...] = (
    Param('port', '/dev/ttyUSB0', "Serial device of the tracker (or the simulator's "
          'pseudo-terminal). A change while configured reopens the port there (a re-enumerated '
          'adapter).'),
    Param('baud_rate', 115200, "Line speed [bit/s], 8N1; must match the unit's DIP switches."
          + _LATER, (1200, 3000000)),
    Param('model', 'liberty', 'Tracker family: liberty, patriot or fastrak.' + _LATER),
    Param('stations', [1], 'Stations (sensor ports, 1-based) to stream; each gets '
          'tracker/pose_<station>.' + _LATER),
    Param('units', 'inches', 'Device units, inches or centimeters; poses are published in '
          'metres either way.' + _LATER),
    Param('hemisphere', '+x', 'Side of the transmitter the sensors stay on (+x, -x, +y, -y, +z, '
          '-z); a wrong choice mirrors the positions.' + _LATER),
    Param('frame_id', 'tracker', 'frame_id of the poses: the transmitter frame.'),
    Param('output_format', 'binary', 'Record encoding, binary or ascii (binary: full float32 '
          'precision and, on LIBERTY/PATRIOT, device timestamps).' + _LATER),
    Param('watchdog_timeout_s', 0.5, 'Silence [s] after which the next recovery step runs '
          '(restart continuous mode, re-initialise, ^Y, reopen the port).', (0.01, 60.0)),
    Param('reinit_wait_s', 3.0, 'Silence after ^Y before the unit takes commands [s]; FASTRAK '
          'needs 10-20.' + _LATER, (0.0, 60.0)),
    Param('autostart', False, 'Configure and activate on start, retrying configure every '
          'second.', read_only=True),
    Param('diagnostics_period_s', 1.0, 'Period of /diagnostics [s].', (0.05, 60.0),
          read_only=True),
)


class _RosLogHandler(logging.Handler):
    """Forward the tracker package's Python log records to the node's ROS logger."""

    def __init__(self, node: LifecycleNode) -> None:
        super().__init__()
        self._logger = node.get_logger()

    def emit(self, record: logging.LogRecord) -> None:
        message = record.getMessage()
        if record.levelno >= logging.ERROR:
            self._logger.error(message)
        elif record.levelno >= logging.WARNING:
            self._logger.warning(message)
        else:
            self._logger.info(message)


class PolhemusDriver(LifecycleNode):
    """Lifecycle node publishing the poses of a Polhemus tracker's stations."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('polhemus_driver', **kwargs)
        declare_parameters(self, PARAMETERS)
        self._device: TrackerDevice | None = None
        self._pose_publishers: dict[int, LifecyclePublisher] = {}    # of PoseStamped
        self._reader: threading.Thread | None = None
        self._stop_reader = threading.Event()
        self.context.on_shutdown(self._stop_reader.set)
        self._lifecycle_label = 'unconfigured'
        self._configure_error = ''
        self._frame_id = str(self.get_parameter('frame_id').value)
        self._last_counts: dict[int, tuple[int, int, int]] = {}
        self._last_diagnostics = time.monotonic()
        self._log_handler = _RosLogHandler(self)
        logging.getLogger('motion_model.tracker').addHandler(self._log_handler)
        # Diagnostics live outside the lifecycle on purpose: an unconfigured driver whose port
        # will not open must still say so on /diagnostics.
        self._diagnostics = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._diagnostics_timer = self.create_timer(
            float(self.get_parameter('diagnostics_period_s').value), self._publish_diagnostics)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._autostart_timer = None
        if self.get_parameter('autostart').value:
            self._autostart_timer = self.create_timer(0.05, self._autostart)

    # ------------------------------------------------------------------------ parameters
    def _on_set_parameters(self, parameters: list[Any]) -> SetParametersResult:
        values = {p.name: p.value for p in parameters}
        try:
            model = parse_model(values.get('model', self.get_parameter('model').value))
            if 'units' in values:
                parse_units(values['units'])
            if 'output_format' in values:
                parse_output_format(values['output_format'])
            if 'hemisphere' in values:
                parse_hemisphere(str(values['hemisphere']))
            stations = list(values.get('stations', self.get_parameter('stations').value))
            limit = max_stations(model)
            if not stations or not all(1 <= s <= limit for s in stations):
                return SetParametersResult(
                    successful=False, reason=f'stations {stations} for {model.value}: expected '
                                             f'a non-empty list within 1-{limit}')
            if 'port' in values and not values['port']:
                return SetParametersResult(successful=False, reason='port must not be empty')
        except TrackerError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        device = self._device
        changed = sorted(set(values) & set(_DEVICE_PARAMETERS))
        if changed and device is not None:
            return SetParametersResult(
                successful=False, reason=f'{", ".join(changed)}: change these while the node '
                                         f'is unconfigured (cleanup first)')
        if device is not None:
            if 'port' in values:
                device.request_port(str(values['port']))
            if 'watchdog_timeout_s' in values:
                device.settings = replace(device.settings,
                                          watchdog_timeout_s=float(values['watchdog_timeout_s']))
        if 'frame_id' in values:
            self._frame_id = str(values['frame_id'])
        return SetParametersResult(successful=True)

    def _settings(self) -> DeviceSettings:
        p = self.get_parameter
        return DeviceSettings(
            port=str(p('port').value), baud_rate=int(p('baud_rate').value),
            model=parse_model(p('model').value),
            stations=tuple(int(s) for s in p('stations').value),
            units=parse_units(p('units').value), hemisphere=str(p('hemisphere').value),
            output_format=parse_output_format(p('output_format').value),
            watchdog_timeout_s=float(p('watchdog_timeout_s').value),
            reinit_wait_s=float(p('reinit_wait_s').value))

    # ------------------------------------------------------------------------- lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Open the port and put the unit in a known state."""
        try:
            device = TrackerDevice(self._settings(), clock=self._now_s)
            device.connect()
        except TrackerError as exc:
            self._configure_error = str(exc)
            self.get_logger().error(f'configure failed: {exc}')
            return TransitionCallbackReturn.FAILURE
        self._configure_error = ''
        self._device = device
        self._last_counts = {}
        for station in device.settings.stations:
            self._pose_publishers[station] = self.create_lifecycle_publisher(
                PoseStamped, f'tracker/pose_{station}', qos_profile_sensor_data)
        self._lifecycle_label = 'inactive'
        self.get_logger().info(
            f'configured {device.settings.model.value} on {device.settings.port}, stations '
            f'{list(device.settings.stations)}, {device.settings.output_format.value}')
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Start continuous output and the reader thread."""
        if self._device is None:
            return TransitionCallbackReturn.FAILURE
        try:
            self._device.start()
        except DeviceError as exc:
            self.get_logger().error(f'activate failed: {exc}')
            return TransitionCallbackReturn.FAILURE
        result = super().on_activate(state)
        self._stop_reader.clear()
        self._reader = threading.Thread(target=self._read_loop, name='polhemus-reader',
                                        daemon=True)
        self._reader.start()
        self._lifecycle_label = 'active'
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop the reader thread and continuous output."""
        self._join_reader()
        if self._device is not None:
            try:
                self._device.stop()
            except DeviceError as exc:
                self.get_logger().warning(f'stopping the stream failed: {exc}')
        self._lifecycle_label = 'inactive'
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Close the port and drop the pose publishers."""
        self._release()
        self._lifecycle_label = 'unconfigured'
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Release everything."""
        self._release()
        self._lifecycle_label = 'finalized'
        return super().on_shutdown(state)

    def destroy_node(self) -> None:
        """Stop the reader and close the port before the node goes (SIGINT path)."""
        self._release()
        logging.getLogger('motion_model.tracker').removeHandler(self._log_handler)
        super().destroy_node()

    def _release(self) -> None:
        self._join_reader()
        if self._device is not None:
            self._device.close()
            self._device = None
        for publisher in self._pose_publishers.values():
            self.destroy_lifecycle_publisher(publisher)
        self._pose_publishers = {}

    def _autostart(self) -> None:
        if self._lifecycle_label == 'unconfigured':
            if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                if self._autostart_timer is not None:
                    self._autostart_timer.timer_period_ns = 1_000_000_000
                return
        if self._lifecycle_label == 'inactive':
            self.trigger_activate()
        if self._autostart_timer is not None:
            self._autostart_timer.cancel()

    # --------------------------------------------------------------------------- reading
    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _read_loop(self) -> None:
        device = self._device
        if device is None:
            return
        frame_id = self._frame_id
        while not self._stop_reader.is_set():
            try:
                batch = device.poll()
            except DeviceError as exc:
                self.get_logger().error(f'reading the tracker failed: {exc}')
                self._stop_reader.wait(0.1)
                continue
            frame_id = self._frame_id
            for record, stamp_s in zip(batch.records, batch.stamps_s):
                publisher = self._pose_publishers.get(record.station)
                if publisher is None:
                    continue
                msg = PoseStamped()
                sec = int(stamp_s // 1.0)
                msg.header.stamp = Time(sec=sec, nanosec=int((stamp_s - sec) * 1e9))
                msg.header.frame_id = frame_id
                p = msg.pose.position
                p.x, p.y, p.z = record.position_m
                w, x, y, z = record.orientation_wxyz
                q = msg.pose.orientation
                q.x, q.y, q.z, q.w = x, y, z, w  # the message is x-y-z-w, the device w-x-y-z
                try:
                    publisher.publish(msg)
                except _rclpy.RCLError:
                    if self.context.ok():
                        raise
                    return  # SIGINT shut the context down under the reader: nowhere to publish

    def _join_reader(self) -> None:
        if self._reader is None:
            return
        self._stop_reader.set()
        if self._device is not None:
            self._device.interrupt()
        self._reader.join(timeout=10.0)
        if self._reader.is_alive():
            self.get_logger().error('the reader thread did not stop within 10 s')
        self._reader = None

    # ----------------------------------------------------------------------- diagnostics
    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        period = max(1e-3, now - self._last_diagnostics)
        self._last_diagnostics = now
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status.append(self._device_status())
        device = self._device
        if device is not None:
            status = device.status()
            expected = update_rate_hz(device.settings.model, len(device.settings.stations))
            for station, stats in sorted(status.decoder.stations.items()):
                before = self._last_counts.get(station, (stats.records, stats.error_records,
                                                         stats.rejected + stats.dropped_bytes))
                problems = stats.rejected + stats.dropped_bytes
                self._last_counts[station] = (stats.records, stats.error_records, problems)
                rate = (stats.records - before[0]) / period
                entry = DiagnosticStatus(name=f'polhemus_driver: station {station}',
                                         hardware_id=self._hardware_id(device))
                entry.level, entry.message = DiagnosticStatus.OK, 'streaming'
                if self._lifecycle_label != 'active':
                    entry.message = f'{self._lifecycle_label}: not streaming'
                elif rate == 0:
                    entry.level, entry.message = DiagnosticStatus.ERROR, 'no records'
                elif stats.error_records > before[1]:
                    entry.level = DiagnosticStatus.WARN
                    entry.message = f'device error flag {_error_text(stats.last_error)}'
                elif problems > before[2]:
                    entry.level, entry.message = DiagnosticStatus.WARN, 'bytes dropped'
                elif rate < 0.8 * expected:
                    entry.level = DiagnosticStatus.WARN
                    entry.message = f'rate {rate:.1f} Hz below the expected {expected:g} Hz'
                entry.values = diagnostic_values(
                    rate_hz=f'{rate:.2f}', expected_rate_hz=f'{expected:g}',
                    records=stats.records, error_records=stats.error_records,
                    last_error=_error_text(stats.last_error), rejected=stats.rejected,
                    dropped_bytes=stats.dropped_bytes)
                msg.status.append(entry)
        self._diagnostics.publish(msg)

    def _device_status(self) -> DiagnosticStatus:
        entry = DiagnosticStatus(name='polhemus_driver: device')
        device = self._device
        if device is None:
            entry.hardware_id = str(self.get_parameter('port').value)
            if self._configure_error:
                entry.level = DiagnosticStatus.ERROR
                entry.message = f'configure failed: {self._configure_error}'
            else:
                entry.level, entry.message = DiagnosticStatus.OK, self._lifecycle_label
            entry.values = diagnostic_values(lifecycle_state=self._lifecycle_label,
                                             configure_error=self._configure_error)
            return entry
        status = device.status()
        entry.hardware_id = self._hardware_id(device)
        entry.level, entry.message = DiagnosticStatus.OK, status.state.value
        if status.state is DeviceState.RECOVERING:
            entry.level = DiagnosticStatus.WARN
            entry.message = f'recovering: {status.recovery_step.name.lower()}'
        elif status.state is DeviceState.DISCONNECTED:
            entry.level = DiagnosticStatus.ERROR
            entry.message = f'disconnected: reopen attempt {status.reopen_attempts}'
        elif not status.bandwidth.fits:
            entry.level, entry.message = DiagnosticStatus.WARN, status.bandwidth.message
        decoder = status.decoder
        age = status.seconds_since_record
        entry.values = diagnostic_values(
            lifecycle_state=self._lifecycle_label, device_state=status.state.value,
            recovery_step=status.recovery_step.name.lower(), recoveries=status.recoveries,
            reopen_attempts=status.reopen_attempts, last_event=status.last_event,
            port=status.port, model=device.settings.model.value,
            output_format=device.settings.output_format.value,
            units=device.settings.units.value, baud_rate=device.settings.baud_rate,
            bandwidth=status.bandwidth.message, bandwidth_fits=status.bandwidth.fits,
            records=decoder.records, error_records=decoder.error_records,
            rejected=decoder.rejected, dropped_bytes=decoder.dropped_bytes,
            resyncs=decoder.resyncs, unexpected_records=decoder.unexpected_records,
            last_rejection=decoder.last_rejection,
            seconds_since_record='' if age is None else f'{age:.3f}')
        return entry

    @staticmethod
    def _hardware_id(device: TrackerDevice) -> str:
        return f'{device.settings.model.value} on {device.settings.port}'


def _error_text(code: int) -> str:
    if not code:
        return ''
    return f'{chr(code)!r} ({code})' if 0x41 <= code <= 0x7a else f'0x{code:02x}'


def main(args: list[str] | None = None) -> None:
    """Run the polhemus_driver node (console script ``polhemus_driver``)."""
    run_node(PolhemusDriver, args)


if __name__ == '__main__':
    main()
