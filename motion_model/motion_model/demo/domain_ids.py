"""ROS_DOMAIN_IDs that no two runs on one machine hold at once: one lock file per ID.

Every run that talks DDS (a multi-process test, ``motion-model demo`` and ``soak``,
``juggling_sim``) claims a free ID with :func:`claim_domain_id`: an exclusive ``flock`` on
``<temp dir>/motion_model-domain-ids/<id>.lock``, held while the run lasts. The kernel drops
the lock when the file is closed or its process ends, however it ends (SIGKILL, a crash), so no
stale lock outlives its holder and nothing needs cleaning up. An ID taken by a run that does
not claim it (a manual run with its own ``ROS_DOMAIN_ID``) is not seen: keep manual runs outside
the claimed range.

The range is 1-100 unless ``MOTION_MODEL_DOMAIN_IDS=FIRST-LAST`` says otherwise: on Linux, ROS
calls 0-101 the safe IDs (Fast DDS derives its UDP ports from the ID, 7400 + 250 ID + ..., and
above 101 they reach the kernel's ephemeral ports), and 0 is every unconfigured node's.
"""

from __future__ import annotations

import fcntl
import os
import pathlib
import tempfile
from typing import List, Tuple

__all__ = ['DomainIdError', 'DomainLease', 'claim_domain_id', 'domain_id_range',
           'RANGE_VARIABLE', 'DEFAULT_RANGE', 'MAX_DOMAIN_ID']

#: The environment variable that sets the claimed range, ``FIRST-LAST`` (inclusive).
RANGE_VARIABLE = 'MOTION_MODEL_DOMAIN_IDS'
DEFAULT_RANGE = (1, 100)
#: Fast DDS's largest valid ID on Linux (its ports pass 65535 above).
MAX_DOMAIN_ID = 232

# Where this process looks first (an offset into the range): spread by the pid, so that
# concurrent runs seldom try the same ID first; then round robin, so that consecutive tests of
# one run use different IDs (a node that outlived its test cannot reach the next one).
_cursor = os.getpid() * 7
# Leases that live as long as the process (claim_domain_id(keep=True)).
_kept: List[DomainLease] = []


class DomainIdError(RuntimeError):
    """No ROS_DOMAIN_ID can be claimed, or the range asked for is wrong."""


class DomainLease:
    """A claimed ROS_DOMAIN_ID: held until :meth:`release` or the end of the process.

    Attributes
    ----------
    domain : int
        The ID.
    path : pathlib.Path
        Its lock file.
    """

    def __init__(self, domain: int, path: pathlib.Path, fd: int) -> None:
        self.domain = domain
        self.path = path
        self._fd: int | None = fd

    @property
    def held(self) -> bool:
        """Whether the lease still holds the lock."""
        return self._fd is not None

    def release(self) -> None:
        """Give the ID back (closing the lock file drops the lock); a second call does nothing."""
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)

    def __enter__(self) -> DomainLease:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def __repr__(self) -> str:
        return f'DomainLease({self.domain}, {"held" if self.held else "released"})'


def domain_id_range(text: str | None = None) -> Tuple[int, int]:
    """Return the claimed range (first, last), from `text` or ``MOTION_MODEL_DOMAIN_IDS``.

    Raises
    ------
    DomainIdError
        When the text is not ``FIRST-LAST`` with 0 <= FIRST <= LAST <= 232.
    """
    if text is None:
        text = os.environ.get(RANGE_VARIABLE, '')
    if not text.strip():
        return DEFAULT_RANGE
    try:
        first_text, last_text = text.split('-')
        first, last = int(first_text), int(last_text)
    except ValueError:
        raise DomainIdError(f'{RANGE_VARIABLE}={text!r}: expected FIRST-LAST, e.g. 1-100') \
            from None
    if not 0 <= first <= last <= MAX_DOMAIN_ID:
        raise DomainIdError(f'{RANGE_VARIABLE}={text!r}: expected 0 <= FIRST <= LAST <= '
                            f'{MAX_DOMAIN_ID}')
    return first, last


def default_lock_dir() -> pathlib.Path:
    """Return the directory of the lock files, shared by every run of this machine."""
    return pathlib.Path(tempfile.gettempdir()) / 'motion_model-domain-ids'


def _lock_dir(path: pathlib.Path | None) -> pathlib.Path:
    directory = default_lock_dir() if path is None else pathlib.Path(path)
    try:
        directory.mkdir(mode=0o777, parents=True, exist_ok=True)
        if directory.stat().st_uid == os.getuid():
            # Sticky and open to all, like /tmp: another user's runs claim IDs here too.
            directory.chmod(0o1777)
    except OSError as error:
        raise DomainIdError(f'cannot create the domain ID lock directory {directory}: {error}') \
            from None
    return directory


def claim_domain_id(first: int | None = None, last: int | None = None, *,
                    lock_dir: pathlib.Path | None = None, keep: bool = False) -> DomainLease:
    """Claim a ROS_DOMAIN_ID that no other run on this machine holds.

    Parameters
    ----------
    first, last : int, optional
        The range to claim from (inclusive); default :func:`domain_id_range`.
    lock_dir : pathlib.Path, optional
        Directory of the lock files (default: one in the temporary directory); runs share IDs
        only through the same directory.
    keep : bool
        Hold the ID until the process exits (no release needed).

    Returns
    -------
    DomainLease
        The claimed ID; ``release()`` it (or use it as a context manager) when the run ends.

    Raises
    ------
    DomainIdError
        When every ID of the range is held (the message names the range and the lock files).
    """
    default_first, default_last = domain_id_range()
    first = default_first if first is None else first
    last = default_last if last is None else last
    if not 0 <= first <= last <= MAX_DOMAIN_ID:
        raise DomainIdError(f'domain IDs {first}-{last}: expected 0 <= first <= last <= '
                            f'{MAX_DOMAIN_ID}')
    global _cursor
    directory = _lock_dir(lock_dir)
    size = last - first + 1
    for step in range(size):
        domain = first + (_cursor + step) % size
        path = directory / f'{domain}.lock'
        try:
            # Read-only is enough for flock, so a file another user created serves as well.
            fd = os.open(path, os.O_RDONLY | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        _cursor = domain - first + 1
        lease = DomainLease(domain, path, fd)
        if keep:
            _kept.append(lease)
        return lease
    raise DomainIdError(f'every ROS_DOMAIN_ID in {first}-{last} is held by another run on this '
                        f'machine (lock files in {directory}); wait for one to end, or widen the '
                        f'range with {RANGE_VARIABLE}=FIRST-LAST')
