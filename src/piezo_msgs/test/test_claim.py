"""NodeClaim: one process per node name and domain on this machine, released when the process ends."""

import subprocess
import sys
import uuid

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
