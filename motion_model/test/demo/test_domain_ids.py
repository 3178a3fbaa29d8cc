"""ROS_DOMAIN_IDs claimed through lock files: two runs never hold the same one.

The claims are made in real separate processes (what two pytest runs, or a demo beside a test
run, are), on a private lock directory, so that this test neither takes nor waits for the IDs
of the runs beside it.
"""

import os
import signal
import subprocess
import sys
import textwrap

from motion_model.demo.domain_ids import claim_domain_id, domain_id_range, DomainIdError
import pytest

# A child that claims `count` IDs in FIRST-LAST, prints them, and holds them until stdin closes.
_HOLDER = textwrap.dedent("""
    import pathlib, sys
    from motion_model.demo.domain_ids import claim_domain_id
    directory = pathlib.Path(sys.argv[1])
    first, last, count = (int(v) for v in sys.argv[2:5])
    leases = [claim_domain_id(first, last, lock_dir=directory) for _ in range(count)]
    print(' '.join(str(lease.domain) for lease in leases), flush=True)
    sys.stdin.read()
""")


def _holder(lock_dir, first, last, count=1):
    """Start a holder process; return it and the IDs it claimed."""
    proc = subprocess.Popen([sys.executable, '-c', _HOLDER, str(lock_dir), str(first),
                             str(last), str(count)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    assert line.strip(), f'the holder claimed nothing (exit {proc.poll()})'
    return proc, [int(v) for v in line.split()]


def _release(proc):
    proc.stdin.close()
    proc.wait(10)


def test_processes_claiming_at_once_never_share_an_id(tmp_path):
    # Eight processes, each taking two IDs of a range of exactly sixteen, all at the same time.
    holders = [subprocess.Popen([sys.executable, '-c', _HOLDER, str(tmp_path), '20', '35', '2'],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
               for _ in range(8)]
    try:
        claimed = [int(v) for proc in holders for v in proc.stdout.readline().split()]
        assert sorted(claimed) == list(range(20, 36))
        # The range is full: a ninth claim, here, is refused with a message naming it.
        with pytest.raises(DomainIdError, match='every ROS_DOMAIN_ID in 20-35 is held'):
            claim_domain_id(20, 35, lock_dir=tmp_path)
    finally:
        for proc in holders:
            _release(proc)


def test_an_id_held_by_another_process_is_skipped_and_freed_when_it_dies(tmp_path):
    proc, (held,) = _holder(tmp_path, 5, 6)
    try:
        with claim_domain_id(5, 6, lock_dir=tmp_path) as lease:
            assert lease.domain == ({5, 6} - {held}).pop()
        # SIGKILL gives no chance to clean up: the kernel drops the lock with the process.
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        with claim_domain_id(held, held, lock_dir=tmp_path) as lease:
            assert lease.domain == held
    finally:
        if proc.poll() is None:
            _release(proc)


def test_claims_in_one_process_differ_and_a_released_id_is_free_again(tmp_path):
    first = claim_domain_id(7, 8, lock_dir=tmp_path)
    second = claim_domain_id(7, 8, lock_dir=tmp_path)
    assert {first.domain, second.domain} == {7, 8}
    with pytest.raises(DomainIdError):
        claim_domain_id(7, 8, lock_dir=tmp_path)
    first.release()
    first.release()     # a second release changes nothing
    assert not first.held and second.held
    again = claim_domain_id(7, 8, lock_dir=tmp_path)
    assert again.domain == first.domain
    again.release()
    second.release()


def test_the_range_comes_from_the_environment_and_bad_ones_are_named(monkeypatch):
    monkeypatch.delenv('MOTION_MODEL_DOMAIN_IDS', raising=False)
    assert domain_id_range() == (1, 100)
    monkeypatch.setenv('MOTION_MODEL_DOMAIN_IDS', '150-160')
    assert domain_id_range() == (150, 160)
    for text in ('150', 'a-b', '10-5', '0-300'):
        with pytest.raises(DomainIdError, match=f'MOTION_MODEL_DOMAIN_IDS={text!r}'):
            domain_id_range(text)
    with pytest.raises(DomainIdError, match='expected 0 <= first'):
        claim_domain_id(5, 4)
