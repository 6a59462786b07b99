"""MatchedPublisher: holds blocks until enough readers are matched, then sends them in order."""

from piezo_waveform.matched import MatchedPublisher


class FakePublisher:
    def __init__(self):
        self.subscribers = 0
        self.sent = []

    def publish(self, msg):
        self.sent.append(msg)

    def get_subscription_count(self):
        return self.subscribers


def test_holds_until_matched_then_sends_in_order():
    pub = FakePublisher()
    m = MatchedPublisher(pub, min_subscribers=2)
    for k in range(3):
        m.publish(k)
    pub.subscribers = 1
    m.flush()
    assert pub.sent == [] and not m.is_open
    pub.subscribers = 2
    m.flush()
    assert pub.sent == [0, 1, 2] and m.is_open
    m.publish(3)
    assert pub.sent == [0, 1, 2, 3]


def test_stays_open_when_a_reader_leaves():
    pub = FakePublisher()
    pub.subscribers = 1
    m = MatchedPublisher(pub)
    m.publish("a")
    pub.subscribers = 0
    m.publish("b")
    assert pub.sent == ["a", "b"]


def test_queue_bound_drops_oldest_and_counts():
    pub = FakePublisher()
    m = MatchedPublisher(pub, min_subscribers=1, max_queue=3)
    for k in range(5):
        m.publish(k)
    assert m.dropped == 2
    pub.subscribers = 1
    m.flush()
    assert pub.sent == [2, 3, 4]


def test_zero_subscribers_required_is_open_at_once():
    pub = FakePublisher()
    MatchedPublisher(pub, min_subscribers=0).publish(1)
    assert pub.sent == [1]


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_a_long_hold_is_reported_then_given_up():
    pub, clock, said = FakePublisher(), Clock(), []
    pub.subscribers = 1
    m = MatchedPublisher(pub, min_subscribers=2, topic="measured_position", report=said.append, clock=clock)
    m.publish("a")
    clock.t += 1.9
    m.flush()
    assert said == []   # start-up, not yet a fault
    clock.t += 0.1
    m.publish("b")
    assert said == ["holding 2 messages of measured_position for 2 s: 1 of 2 readers matched"]
    clock.t += 1.0
    m.flush()
    assert len(said) == 1   # reported at most every 2 s
    clock.t += 7.0   # 10 s after the first held message
    m.flush()
    assert m.is_open and m.gave_up and pub.sent == ["a", "b"]
    assert said[-1].startswith("measured_position: 1 of 2 readers matched after 10 s; sending the 2 held")


def test_a_hold_that_ends_in_time_says_nothing():
    pub, clock, said = FakePublisher(), Clock(), []
    m = MatchedPublisher(pub, min_subscribers=1, report=said.append, clock=clock)
    m.publish("a")
    clock.t += 1.5
    pub.subscribers = 1
    m.flush()
    assert pub.sent == ["a"] and said == [] and not m.gave_up
