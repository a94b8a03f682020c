"""Target host names at the edge (mavform/hostnames.py): looked up once per TTL, numeric addresses never."""

from __future__ import annotations

from mavform.hostnames import HostNames, is_numeric, lookup_ipv4


class FakeDns:
    def __init__(self):
        self.table: dict[str, str] = {}
        self.asked: list[str] = []

    def __call__(self, host):
        self.asked.append(host)
        return self.table.get(host)


def test_a_name_is_looked_up_once_per_ttl_and_followed_when_it_moves_or_appears():
    """Before, every datagram to a name asked the resolver (sendto with a name); a GCS container that comes up
    after the fleet, or moves, is still followed, within the TTL."""
    dns, now = FakeDns(), [0.0]
    names = HostNames(["gcs", "127.0.0.1", "::1"], ttl_s=5.0, clock=lambda: now[0], lookup=dns)
    assert names.hosts == {"gcs"} and names
    assert names.address(("gcs", 14550)) is None                     # not up yet: nothing sent
    for _ in range(100):
        names.address(("gcs", 14550))
    assert dns.asked == ["gcs"]                                      # one query, not 101
    assert names.address(("127.0.0.1", 14540)) == ("127.0.0.1", 14540) and dns.asked == ["gcs"]   # as given
    dns.table["gcs"] = "10.0.0.7"
    now[0] = 5.0
    assert names.address(("gcs", 14550)) == ("10.0.0.7", 14550)     # up: reached within the TTL
    dns.table["gcs"] = "10.0.0.9"
    now[0] = 7.0
    assert names.address(("gcs", 14550)) == ("10.0.0.7", 14550)     # cached
    now[0] = 10.0
    assert names.address(("gcs", 14550)) == ("10.0.0.9", 14550)     # moved: followed
    assert len(dns.asked) == 3


def test_numeric_addresses_need_no_names_and_the_real_resolver_answers():
    assert not HostNames(["127.0.0.1", "0.0.0.0", "fe80::1"])
    assert is_numeric("10.1.2.3") and is_numeric("::1") and not is_numeric("localhost")
    assert lookup_ipv4("localhost") == "127.0.0.1" and lookup_ipv4("no-such-host.invalid") is None
