"""Node executables as child processes: the demo's loop and the multi-process tests share this.

A :class:`NodeProcess` runs one installed executable of the package (what ``ros2 run`` starts)
in a session of its own (a terminal's Ctrl-C reaches only the parent, which stops the children),
on a given ROS_DOMAIN_ID confined to this machine, with its output in a log file.
"""

from __future__ import annotations

import math
import os
import pathlib
import signal
import subprocess
from typing import Any, Dict, IO, List, Sequence

from ament_index_python.packages import get_package_prefix

__all__ = ['NodeProcess', 'cpu_seconds', 'rss_bytes', 'group_rss_bytes', 'executable',
           'param_text', 'ros_env']


def ros_env(domain: int, **extra: str) -> Dict[str, str]:
    """Return the environment for a ROS process on `domain`, confined to this machine."""
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    env.update(extra)
    return env


def executable(name: str, package: str = 'motion_model') -> str:
    """Return the path of an installed node executable, as ``ros2 run`` finds it."""
    path = pathlib.Path(get_package_prefix(package), 'lib', package, name)
    if not path.exists():
        raise FileNotFoundError(f'executable {name!r} of package {package!r} not found at '
                                f'{path}: run `make env`')
    return str(path)


def param_text(value: Any) -> str:
    """Return `value` as a ``-p name:=VALUE`` text (ROS reads it as YAML)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ','.join(param_text(v) for v in value) + ']'
    if isinstance(value, float) and not math.isfinite(value):
        # The YAML spellings.
        return '.nan' if math.isnan(value) else ('.inf' if value > 0 else '-.inf')
    return str(value)


def cpu_seconds(pid: int) -> float | None:
    """Return the CPU time (user + system) process `pid` used so far [s]; None without /proc."""
    try:
        fields = pathlib.Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')
    except (OSError, ValueError, IndexError):
        return None


def rss_bytes(pid: int) -> int | None:
    """Return the resident memory of process `pid` (VmRSS) [bytes]; None without /proc."""
    try:
        for line in pathlib.Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None     # a zombie has no VmRSS line


def group_rss_bytes(pgid: int) -> int | None:
    """Return the resident memory of the processes of group `pgid` together [bytes].

    A node started with :class:`NodeProcess` leads a group of its own; the sum also counts a
    helper process it may have started. None when no process of the group is left.
    """
    total, found = 0, False
    for entry in pathlib.Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / 'stat').read_text().rsplit(')', 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[2]) != pgid:
            continue
        rss = rss_bytes(int(entry.name))
        if rss is not None:
            total, found = total + rss, True
    return total if found else None


class NodeProcess:
    """A node executable running as a child process; stopped with SIGINT, then SIGKILL.

    Parameters
    ----------
    name : str
        Executable name in the motion_model package (or a label when `command` is given).
    domain : int
        ROS_DOMAIN_ID of the process.
    log_dir : pathlib.Path
        Where the process's combined stdout/stderr goes (``<name>.log``).
    params_file : str, optional
        A YAML parameter file passed with ``--params-file``.
    params : dict, optional
        Parameter overrides passed as ``-p name:=value``.
    remaps : dict, optional
        Name remappings passed as ``-r from:=to``.
    args : sequence of str, optional
        Arguments before ``--ros-args``.
    command : sequence of str, optional
        Run this command instead of an installed executable (no ROS arguments added).
    env : dict, optional
        Extra environment variables.
    nice : int, optional
        Niceness of the process (negative needs the permission to raise priority).
    prefix : sequence of str, optional
        A command to run the node under, e.g. ``['ip', 'netns', 'exec', 'robot']`` (a network
        namespace). It must exec the node in its own process, as ``ip netns exec`` does, so
        that the signals and the CPU time are the node's.

    Use it as a context manager (started on entry, stopped on exit) or call :meth:`start`.
    """

    def __init__(self, name: str, domain: int, log_dir: pathlib.Path | str, *,
                 params_file: str | None = None, params: Dict[str, Any] | None = None,
                 remaps: Dict[str, str] | None = None, args: Sequence[str] = (),
                 command: Sequence[str] | None = None, env: Dict[str, str] | None = None,
                 nice: int = 0, prefix: Sequence[str] = ()) -> None:
        if command is None:
            cmd = [executable(name), *args]
            ros_args: List[str] = []
            if params_file:
                ros_args += ['--params-file', params_file]
            for key, value in (params or {}).items():
                ros_args += ['-p', f'{key}:={param_text(value)}']
            for src, dst in (remaps or {}).items():
                ros_args += ['-r', f'{src}:={dst}']
            if ros_args:
                cmd += ['--ros-args', *ros_args]
        else:
            cmd = list(command)
        self.name = name
        self.cmd = [*prefix, *cmd]
        self.nice = nice
        self.log_path = pathlib.Path(log_dir) / f'{name}.log'
        self._env = ros_env(domain, **(env or {}))
        self.proc: subprocess.Popen[bytes] | None = None
        self._log: IO[bytes] | None = None

    def start(self) -> NodeProcess:
        """Start the process; return self."""
        self._log = open(self.log_path, 'wb')
        self.proc = subprocess.Popen(self.cmd, stdout=self._log, stderr=subprocess.STDOUT,
                                     env=self._env, start_new_session=True)
        if self.nice:
            try:
                os.setpriority(os.PRIO_PROCESS, self.proc.pid, self.nice)
            except OSError as error:
                print(f'{self.name}: cannot set niceness {self.nice} ({error}); running at the '
                      'default')
        return self

    def __enter__(self) -> NodeProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def alive(self) -> bool:
        """Return whether the process is still running."""
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout: float = 10.0) -> int | None:
        """Stop with SIGINT (then SIGKILL after `timeout` seconds); return the exit code."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            for sig, wait in ((signal.SIGINT, timeout), (signal.SIGKILL, 5.0)):
                try:
                    os.killpg(self.proc.pid, sig)
                except ProcessLookupError:
                    break
                try:
                    self.proc.wait(wait)
                    break
                except subprocess.TimeoutExpired:
                    continue
        if self._log is not None:
            self._log.close()
        return self.proc.returncode

    def output(self) -> str:
        """Return what the process has printed so far."""
        if self._log is not None and not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors='replace') if self.log_path.exists() else ''

    def tail(self, lines: int = 25) -> str:
        """Return the last `lines` lines of the output, indented."""
        return '\n'.join(f'    {line}' for line in self.output().splitlines()[-lines:])

    def cpu_seconds(self) -> float | None:
        """Return the CPU time the process used so far [s] (None where /proc is missing)."""
        return None if self.proc is None else cpu_seconds(self.proc.pid)

    def rss_bytes(self) -> int | None:
        """Return the resident memory of the process and its group [bytes] (None: not running)."""
        proc = self.proc
        return None if proc is None or proc.poll() is not None else group_rss_bytes(proc.pid)

    def signal(self, sig: int) -> bool:
        """Send `sig` to the process's group; return False when it has already exited."""
        proc = self.proc
        if proc is None or proc.poll() is not None:
            return False
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return False
        return True
