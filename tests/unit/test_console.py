"""The simulated firmware's console: packets as console.c cuts them, the banner's choices."""

from __future__ import annotations

from sim.crazyflie.console import TX_QUEUE, Console, boot_banner, boot_estimator


def test_a_packet_holds_at_most_one_line_and_30_bytes_never_half_a_character():
    c = Console()
    c.print("short\n" + "x" * 29 + "é tail\n")
    packets = list(c.queue)
    assert packets[0] == b"short\n"
    assert all(len(p) <= 30 for p in packets)
    assert packets[1] == b"x" * 29, "the two-byte character moves to the next packet"
    assert b"".join(packets).decode() == "short\n" + "x" * 29 + "é tail\n"
    for p in packets:
        p.decode("utf-8")   # cflib decodes each packet on its own, strictly


def test_the_queue_holds_200_packets_and_counts_the_rest():
    c = Console()
    c.print("line\n" * (TX_QUEUE + 5))
    assert len(c.queue) == TX_QUEUE and c.dropped == 5


def test_a_positioning_deck_forces_the_kalman_filter_in_the_banner():
    assert boot_estimator(("ledring",), 1) == 1
    assert boot_estimator(("flow2", "ledring"), 1) == 2
    lines = boot_banner(("flow2",), {"flow2": "bcFlow2"}, 2, 1, (1, 2, 3), 1000)
    assert "SYS: I am 0x000000010000000200000003 and I have 1024KB of flash!" in lines
    assert "DECK_CORE: Calling INIT on driver bcFlow2 for deck 0" in lines
    assert "DECK_CORE: Deck 0 test [OK]." in lines
    assert lines[-1] == "STAB: Starting stabilizer loop"
