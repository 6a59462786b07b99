"""NodeClaim: one process per node name and domain on this machine, released when the process ends."""

import subprocess
import sys
import uuid

import pytest
from piezo_waveform.claim import NodeClaim, held_claims


def fqn():
    return f"/test_{uuid.uuid4().hex[:8]}/node"


def test_second_claim_fails_naming_the_holder_and_release_frees_it():
    name = fqn()
    first = NodeClaim(7, name)
    assert first.acquire() is None
    assert held_claims(7, [name]) == {name: __import__("os").getpid()}
    second = NodeClaim(7, name)
    assert second.acquire() == __import__("os").getpid()
    assert NodeClaim(8, name).acquire() is None          # another domain is another graph
    first.release()
    assert held_claims(7, [name]) == {}
    assert second.acquire() is None
    second.release()


def test_a_killed_holder_releases_its_claim():
    name = fqn()
    code = ("import sys, time; from piezo_waveform.claim import NodeClaim; "
            f"c = NodeClaim(3, {name!r}); assert c.acquire() is None; print('held', flush=True); time.sleep(60)")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "held"
        assert held_claims(3, [name]) == {name: proc.pid}
        assert NodeClaim(3, name).acquire() == proc.pid
    finally:
        proc.kill()
        proc.wait()
    assert held_claims(3, [name]) == {}
    claim = NodeClaim(3, name)
    assert claim.acquire() is None
    claim.release()


def test_domain_leases_are_unique_across_processes_and_freed_when_the_holder_dies(tmp_path, monkeypatch):
    from piezo_waveform import claim

    monkeypatch.setattr(claim, "claim_dir", lambda: tmp_path)
    first = claim.lease_domain_id(10, 12, start=0)
    second = claim.lease_domain_id(10, 12, start=0)
    assert (first.domain_id, second.domain_id) == (10, 11)
    # Another process holding 12 leaves the range full ...
    holder = subprocess.Popen([sys.executable, "-c", (
        "import fcntl, os, sys, time\n"
        f"fd = os.open({str(tmp_path / 'domain_lease12.lock')!r}, os.O_RDWR | os.O_CREAT)\n"
        "fcntl.flock(fd, fcntl.LOCK_EX); print('held', flush=True); time.sleep(60)\n")],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(RuntimeError, match=r"every ROS domain id in \[10, 12\]"):
            claim.lease_domain_id(10, 12, start=0)
    finally:
        holder.kill()
        holder.wait()
    # ... and its death frees 12 at once; a released lease is free again too.
    assert claim.lease_domain_id(10, 12, start=2).domain_id == 12
    first.release()
    assert claim.lease_domain_id(10, 12, start=0).domain_id == 10
    with pytest.raises(ValueError):
        claim.lease_domain_id(5, 300)
