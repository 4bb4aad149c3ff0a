"""Zenoh field profile with real sessions on loopback (ports 17700-17789).

Honest nodes (agent1, gcs) run the field profile. Intruders: a plain-TCP peer, a TLS peer without
a certificate, a peer with a certificate from another CA (no session, no data either way), a
certified node with an unknown CN (session, but nothing passes the default deny), and agent2
putting on agent1's keys and on cmd keys (not delivered). The same spoof without the rules is
delivered, so the test can fail.
"""

from __future__ import annotations

import dataclasses
import threading
import time

import pytest

from comms.security import FieldSecurity
from comms.security.keygen import KeyLayout, issue_node_cert
from comms.session import ZenohConfig, ZenohTransport
from polling import wait_for
from security_fixtures import keydir, open_agent1_and_gcs, other_ca_keydir, zenoh_cfg  # noqa: F401 (pytest fixtures)

pytestmark = pytest.mark.timeout(60)
SWARM = "sec"


class Sink:
    def __init__(self) -> None:
        self.items: list[tuple[str, bytes]] = []
        self._lock = threading.Lock()

    def __call__(self, key: str, payload: bytes) -> None:
        with self._lock:
            self.items.append((key, payload))

    def payloads(self) -> set[bytes]:
        with self._lock:
            return {p for _, p in self.items}


def _cfg(port: int, connect: tuple[int, ...], sec: FieldSecurity | None, tls: bool = True) -> ZenohConfig:
    return zenoh_cfg(SWARM, port, connect, sec, tls)




def _wait(pred, timeout_s: float = 3.0):
    return wait_for(pred, timeout_s)


def _peers(tr: ZenohTransport) -> set[str]:
    return {str(z) for z in tr.session.info.peers_zid()}


@pytest.fixture(scope="module")
def honest(keydir):
    """agent1 (listens 17701) and gcs (17702, connects to agent1), both with the field profile."""
    made = []
    try:
        a1, gcs = open_agent1_and_gcs(keydir, SWARM, 17701, 17702, made)
        sinks = {"agent1": Sink(), "gcs": Sink()}
        a1.subscribe(f"d2oc/{SWARM}/**", sinks["agent1"], history=False)
        gcs.subscribe(f"d2oc/{SWARM}/**", sinks["gcs"], history=False)
        assert _wait(lambda: str(gcs.session.info.zid()) in _peers(a1), 5.0)
        yield a1, gcs, sinks
    finally:
        for t in made:
            t.close()


def _intruder_gets_nothing(honest, cfg: ZenohConfig, tag: bytes) -> None:
    a1, gcs, sinks = honest
    bad = ZenohTransport(cfg, "intruder")
    try:
        # the intruder's own session must open (its connects are retried), else the test tries nothing
        assert bad.wait_open(5.0), "the intruder's session did not open: the test would prove nothing"
        heard = Sink()
        bad.subscribe(f"d2oc/{SWARM}/**", heard, history=False)
        time.sleep(1.0)
        bad_zid = str(bad.session.info.zid())
        for _ in range(5):
            bad.put(f"d2oc/{SWARM}/agent/1/samples", tag)
            a1.put(f"d2oc/{SWARM}/agent/1/status", b"genuine-" + tag)
            time.sleep(0.1)
        assert _wait(lambda: b"genuine-" + tag in sinks["gcs"].payloads()), "honest traffic must still flow"
        time.sleep(0.3)
        assert bad_zid not in _peers(a1) and bad_zid not in _peers(gcs)
        assert tag not in sinks["agent1"].payloads() | sinks["gcs"].payloads()
        assert heard.payloads() <= {tag}, f"intruder received {heard.payloads() - {tag}}"  # only its own puts
        assert not [p for _, p in heard.items if p.startswith(b"genuine-")], "intruder got honest traffic"
    finally:
        bad.close()


def test_plain_tcp_peer_gets_no_session_and_no_data(honest):
    _intruder_gets_nothing(honest, _cfg(17710, (17701, 17702), None), b"plain")


def test_tls_peer_without_certificate_gets_nothing(honest, keydir):
    lay = KeyLayout(keydir)
    cfg = _cfg(17711, (17701, 17702), None)
    d_tls = {"root_ca_certificate": str(lay.ca_cert)}

    class NoCert(ZenohConfig):
        def to_zenoh_dict(self):
            d = super().to_zenoh_dict()
            d["transport"]["link"]["tls"] = d_tls
            return d

    cfg = NoCert(**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)
                    if f.name not in ("listen_endpoints", "connect_endpoints")},
                 listen_endpoints=(),       # connect-only: a TLS listener without a certificate cannot open
                 connect_endpoints=("tls/127.0.0.1:17701", "tls/127.0.0.1:17702"))
    _intruder_gets_nothing(honest, cfg, b"nocert")


def test_peer_with_certificate_from_another_ca_gets_nothing(honest, keydir, other_ca_keydir):
    sec = FieldSecurity.from_key_dir(other_ca_keydir, "agent1", "1-5")
    # it trusts our CA (so only our side's client authentication can stop it)
    sec = dataclasses.replace(sec, root_ca_path=str(KeyLayout(keydir).ca_cert))
    _intruder_gets_nothing(honest, _cfg(17712, (17701, 17702), sec), b"otherca")


def test_certified_node_with_unknown_cn_is_denied_everything(honest, keydir, tmp_path):
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    lay = KeyLayout(keydir)
    ca_key = serialization.load_pem_private_key(lay.ca_key.read_bytes(), None)
    ca_cert = x509.load_pem_x509_certificate(lay.ca_cert.read_bytes())
    key, cert = issue_node_cert("intruder", ca_key, ca_cert)
    kp, cp = tmp_path / "intruder.key", tmp_path / "intruder.pem"
    kp.write_bytes(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                     serialization.NoEncryption()))
    kp.chmod(0o600)
    cp.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    sec = FieldSecurity(str(lay.ca_cert), str(cp), str(kp), agent_sysids=(1, 2, 3, 4, 5), access_control=False)
    a1, gcs, sinks = honest
    bad = ZenohTransport(_cfg(17713, (17701, 17702), sec), "intruder")
    try:
        assert bad.wait_open(3.0)
        heard = Sink()
        bad.subscribe(f"d2oc/{SWARM}/**", heard, history=False)
        assert _wait(lambda: str(bad.session.info.zid()) in _peers(a1), 5.0), "a CA-signed node gets a session"
        time.sleep(0.5)
        for _ in range(5):
            bad.put(f"d2oc/{SWARM}/agent/0/cmd", b"unknown-cn")
            a1.put(f"d2oc/{SWARM}/agent/1/status", b"genuine-unknown")
            time.sleep(0.1)
        assert _wait(lambda: b"genuine-unknown" in sinks["gcs"].payloads())
        time.sleep(0.3)
        assert b"unknown-cn" not in sinks["agent1"].payloads() | sinks["gcs"].payloads()
        assert heard.payloads() <= {b"unknown-cn"}  # its subscriber declaration was denied too
    finally:
        bad.close()


def _spoof_round(a1, gcs, sinks, agent2: ZenohTransport, tag: bytes) -> set[bytes]:
    heard = Sink()
    agent2.subscribe(f"d2oc/{SWARM}/**", heard, history=False)
    assert _wait(lambda: str(agent2.session.info.zid()) in _peers(a1), 5.0)
    time.sleep(0.5)
    for _ in range(5):
        agent2.put(f"d2oc/{SWARM}/agent/1/samples", tag + b"-samples1")
        agent2.put(f"d2oc/{SWARM}/agent/1/status", tag + b"-status1")
        agent2.put(f"d2oc/{SWARM}/agent/0/cmd", tag + b"-cmd0")
        agent2.put(f"d2oc/{SWARM}/agent/1/cmd", tag + b"-cmd1")
        agent2.put(f"d2oc/{SWARM}/agent/2/samples", tag + b"-own")
        gcs.put(f"d2oc/{SWARM}/agent/0/cmd", tag + b"-gcs-cmd")
        time.sleep(0.1)
    assert _wait(lambda: tag + b"-own" in sinks["gcs"].payloads() and tag + b"-gcs-cmd" in sinks["agent1"].payloads())
    assert _wait(lambda: tag + b"-gcs-cmd" in heard.payloads()), "agent2 may still subscribe"
    time.sleep(0.3)
    return sinks["agent1"].payloads() | sinks["gcs"].payloads()


SPOOFS = (b"-samples1", b"-status1", b"-cmd0", b"-cmd1")


def test_agent2_cannot_put_on_agent1_keys_or_cmd_keys(honest, keydir):
    a1, gcs, sinks = honest
    # agent2 itself runs without rules, as a compromised node would
    sec = dataclasses.replace(FieldSecurity.from_key_dir(keydir, "agent2", "1-5"), access_control=False)
    agent2 = ZenohTransport(_cfg(17714, (17701, 17702), sec), "agent2")
    try:
        got = _spoof_round(a1, gcs, sinks, agent2, b"acl")
        for s in SPOOFS:
            assert b"acl" + s not in got, f"spoof {s} delivered despite the rules"
    finally:
        agent2.close()


def test_without_rules_the_same_spoof_is_delivered(keydir):
    def sec(cn):
        return dataclasses.replace(FieldSecurity.from_key_dir(keydir, cn, "1-5"), access_control=False)

    made = []
    try:
        a1 = ZenohTransport(_cfg(17721, (), sec("agent1")), "agent1-open")
        made.append(a1)
        gcs = ZenohTransport(_cfg(17722, (17721,), sec("gcs")), "gcs-open")
        made.append(gcs)
        sinks = {"agent1": Sink(), "gcs": Sink()}
        a1.subscribe(f"d2oc/{SWARM}/**", sinks["agent1"], history=False)
        gcs.subscribe(f"d2oc/{SWARM}/**", sinks["gcs"], history=False)
        agent2 = ZenohTransport(_cfg(17723, (17721, 17722), sec("agent2")), "agent2-open")
        made.append(agent2)
        got = _spoof_round(a1, gcs, sinks, agent2, b"open")
        assert _wait(lambda: all(b"open" + s in sinks["gcs"].payloads() | sinks["agent1"].payloads()
                                 for s in SPOOFS))
    finally:
        for t in made:
            t.close()


def test_late_joiner_gets_the_cached_sample_through_the_rules(keydir):
    """zenoh's advanced publisher cache (late-joining ground station) lives under verbatim '@adv'
    chunks that '**' does not match: the rules must allow it explicitly."""
    made = []
    try:
        cfg = dataclasses.replace(_cfg(17731, (), FieldSecurity.from_key_dir(keydir, "agent1", "1-5")), history=True)
        a1 = ZenohTransport(cfg, "agent1-hist")
        made.append(a1)
        assert a1.wait_open(5)
        for i in range(3):
            a1.put(f"d2oc/{SWARM}/agent/1/samples", b"hist%d" % i)
        assert a1.flush(3.0)
        time.sleep(0.3)
        gcfg = dataclasses.replace(_cfg(17732, (17731,), FieldSecurity.from_key_dir(keydir, "gcs", "1-5")), history=True)
        gcs = ZenohTransport(gcfg, "gcs-late")
        made.append(gcs)
        got = Sink()
        gcs.subscribe(f"d2oc/{SWARM}/agent/*/samples", got)
        assert _wait(lambda: b"hist2" in got.payloads(), 8.0), got.items
    finally:
        for t in made:
            t.close()
