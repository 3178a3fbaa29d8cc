"""The soak's processes: the loop's and the recording's nodes, their crashes, memory and logs.

:class:`SoakNodes` starts every node as a child process (:class:`~motion_model.demo.processes.
NodeProcess`), the loop's with the demo's overrides, the recording set-up's in their own
namespace; it starts again a node that exited on its own (a crash, recorded), samples the
resident memory of every instance after its warm-up and at its end, and at the end stops them
all and reads their logs for tracebacks.
"""

from __future__ import annotations

import pathlib
import re
import signal
from typing import Any, Callable, Dict, List, Tuple

from motion_model.demo import loop_config
from motion_model.demo.processes import executable, NodeProcess
from motion_model.demo.run import start_child
from motion_model.testing.soak.report import rss_growth

__all__ = ['SoakNodes', 'RECORDING_NS', 'NODES', 'RSS_PERIOD_S']

#: The recording set-up of record_demonstrations.launch.py lives here, so that its ``phase``
#: and ``events`` stay apart from the loop's.
RECORDING_NS = '/recording'
#: Every process of the soak, in the order they start: the simulated tracker, the loop, the
#: recording set-up.
NODES = ('polhemus_sim', 'juggling_world', 'arm_sim', 'trajectory_server', 'polhemus_driver',
         'phase_segmenter')
#: Seconds between two samples of the memory series.
RSS_PERIOD_S = 30.0
_TRACEBACK = re.compile(r'^Traceback \(most recent call last\):', re.MULTILINE)


class SoakNodes:
    """The nodes of a soak as child processes, every instance of each kept (the newest last).

    Parameters
    ----------
    domain : int
        ROS_DOMAIN_ID of every process.
    log_dir : pathlib.Path
        Where their logs go (an instance started again logs into ``<name>.<number>/``).
    overrides : dict
        Per node of the loop, its parameter overrides (:func:`loop_config.loop_overrides`).
    tracker : tuple of (pathlib.Path, pathlib.Path, int)
        The simulated tracker's serial link, its control socket and its seed.
    warmup_s : float
        How long an instance runs before its first memory sample [s].
    clock : callable
        Seconds since the run started.
    """

    def __init__(self, domain: int, log_dir: pathlib.Path, overrides: Dict[str, Dict[str, Any]],
                 tracker: Tuple[pathlib.Path, pathlib.Path, int], warmup_s: float,
                 clock: Callable[[], float]) -> None:
        self.domain = domain
        self.log_dir = log_dir
        self.overrides = overrides
        self.link, self.control, self.seed = tracker
        self.warmup_s = warmup_s
        self.clock = clock
        self.instances: Dict[str, List[NodeProcess]] = {}
        self.started_at: Dict[Tuple[str, int], float] = {}
        self.expected_exit: set = set()     # instances stopped on purpose
        self.crashes: List[Dict[str, Any]] = []
        self.paused: NodeProcess | None = None     # an instance while SIGSTOPped
        self.rss: Dict[Tuple[str, int], Dict[str, Any]] = {}
        self.rss_series: Dict[str, List[Tuple[float, int | None]]] = {}
        self.exit_codes: Dict[str, int | None] = {}
        self._next_rss = 0.0

    # -- starting and stopping ---------------------------------------------------------------
    def _log_dir(self, name: str) -> pathlib.Path:
        count = len(self.instances.get(name, []))
        path = self.log_dir if count == 0 else self.log_dir / f'{name}.{count + 1}'
        path.mkdir(parents=True, exist_ok=True)
        return path

    def start(self, name: str) -> NodeProcess:
        """Start (or start again) node `name`; return its process."""
        log_dir = self._log_dir(name)
        if name in self.overrides:
            child = start_child(name, self.domain, log_dir, self.overrides[name])
        elif name == 'polhemus_sim':
            child = NodeProcess(name, self.domain, log_dir, command=[
                executable('polhemus_sim'), '--link', str(self.link), '--control',
                str(self.control), '--seed', str(self.seed)]).start()
        else:
            params: Dict[str, Any] = {'port': str(self.link), 'autostart': True} \
                if name == 'polhemus_driver' else {}
            child = NodeProcess(name, self.domain, log_dir,
                                params_file=str(loop_config.config_dir() / f'{name}.yaml'),
                                params=params, remaps={'__ns': RECORDING_NS}).start()
        self.instances.setdefault(name, []).append(child)
        self.started_at[(name, len(self.instances[name]))] = self.clock()
        return child

    def restart_clock(self) -> None:
        """Count every instance as started at 0: the run's clock starts again."""
        self.started_at = dict.fromkeys(self.started_at, 0.0)

    def running(self, name: str) -> NodeProcess:
        """Return the running instance of node `name`."""
        return self.instances[name][-1]

    def kill(self, name: str) -> None:
        """Kill the running instance of `name` (SIGKILL), on purpose: no crash."""
        child = self.running(name)
        self.expected_exit.add(id(child))
        self._sample_rss(name, len(self.instances[name]), child, 'end')
        child.signal(signal.SIGKILL)
        child.stop()

    def pause(self, name: str) -> bool:
        """Stop the running instance of `name` (SIGSTOP); return False when it is not running."""
        child = self.running(name)
        if not child.signal(signal.SIGSTOP):
            return False
        self.paused = child
        return True

    def resume(self) -> None:
        """Continue the paused instance (SIGCONT)."""
        if self.paused is not None:
            self.paused.signal(signal.SIGCONT)
            self.paused = None

    def check_children(self) -> List[str]:
        """Record a node that exited on its own as a crash and start it again; return which."""
        restarted = []
        for name, instances in self.instances.items():
            child = instances[-1]
            if child.alive() or id(child) in self.expected_exit:
                continue
            code = child.proc.returncode if child.proc is not None else None
            self.crashes.append({'node': name, 'instance': len(instances),
                                 't_s': round(self.clock(), 3), 'exit_code': code,
                                 'log': str(child.log_path), 'tail': child.tail(15)})
            print(f'soak: {name} exited with code {code} at {self.clock():.1f} s (a crash); '
                  f'starting it again; its last output:\n{child.tail(15)}', flush=True)
            self._sample_rss(name, len(instances), child, 'end')
            child.stop()
            restarted.append(name)
        for name in restarted:
            self.start(name)
        return restarted

    def close(self) -> None:
        """Stop every instance still running (SIGINT); keep the newest instances' exit codes."""
        self.resume()
        for name, instances in self.instances.items():
            for child in instances:
                code = child.stop()
                if child is instances[-1]:
                    self.exit_codes[name] = code

    # -- memory ------------------------------------------------------------------------------
    def _sample_rss(self, name: str, instance: int, child: NodeProcess, which: str) -> None:
        entry = self.rss.setdefault((name, instance), {'start_bytes': None, 'end_bytes': None,
                                                       'started_s': None})
        value = child.rss_bytes()
        if value is not None:
            entry[f'{which}_bytes'] = value
            if which == 'start':
                entry['started_s'] = round(self.clock(), 3)

    def sample_memory(self) -> None:
        """Take the start sample of each instance past its warm-up; every RSS_PERIOD_S a series."""
        now = self.clock()
        for name, instances in self.instances.items():
            for number, child in enumerate(instances, 1):
                entry = self.rss.get((name, number))
                if (entry is None or entry['start_bytes'] is None) and child.alive() \
                        and now >= self._started_at(name, number) + self.warmup_s:
                    self._sample_rss(name, number, child, 'start')
        if now >= self._next_rss:
            self._next_rss = now + RSS_PERIOD_S
            for name, instances in self.instances.items():
                self.rss_series.setdefault(name, []).append(
                    (round(now, 1), instances[-1].rss_bytes()))

    def sample_end(self) -> None:
        """Take the last memory sample of every running instance."""
        for name, instances in self.instances.items():
            self._sample_rss(name, len(instances), instances[-1], 'end')

    def _started_at(self, name: str, number: int) -> float:
        return self.started_at.get((name, number), 0.0)

    def _lived(self, name: str, number: int) -> float:
        """Return how long instance `number` of `name` ran in the run [s] (until its successor)."""
        end = self.started_at.get((name, number + 1), self.clock())
        return end - self._started_at(name, number)

    # -- the report --------------------------------------------------------------------------
    def report(self) -> Dict[str, Any]:
        """Return the report's part of the processes: tracebacks, memory, crashes, exits."""
        tracebacks: Dict[str, int] = {}
        examples: List[str] = []
        rss_rows = []
        young: List[str] = []
        for name, instances in self.instances.items():
            for number, child in enumerate(instances, 1):
                label = name if number == 1 else f'{name}.{number}'
                text = child.output()
                found = list(_TRACEBACK.finditer(text))
                tracebacks[label] = len(found)
                for match in found[:2]:
                    examples.append(f'{label}: ' + text[match.start():match.start() + 2000])
                entry = self.rss.get((name, number), {})
                start, end = entry.get('start_bytes'), entry.get('end_bytes')
                if name == 'polhemus_sim':
                    continue    # the simulated hardware, not a node
                if start is None and child.proc is not None and child.proc.returncode in (
                        0, -signal.SIGKILL) and self._lived(name, number) < self.warmup_s:
                    # Killed, or stopped at the end, before its warm-up was over.
                    young.append(label)
                    continue
                rss_rows.append({'node': label, 'start_bytes': start, 'end_bytes': end,
                                 'start_s': entry.get('started_s'),
                                 'growth': rss_growth(start, end)})
        return {'crashes': self.crashes, 'tracebacks': tracebacks,
                'traceback_examples': examples, 'rss': rss_rows, 'rss_too_young': young,
                'rss_series': self.rss_series, 'exit_codes': dict(self.exit_codes)}
