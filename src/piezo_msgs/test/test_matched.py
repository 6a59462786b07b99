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
