"""The partner's side of a negotiation (agent j): the Bid it gives an Offer, and what it does
when the planner's Decision, a Restore or a Levy comes (DESIGN.md "Algorithm 1 over the wire").

Nothing changes on an Offer: the partner only remembers its Bid, and settles on the Decision,
so a lost or late message leaves both sides on their old, consistent routes. It writes none of
the agent's own state either: it answers with the Karma to move and the route to adopt, and the
brain, which alone owns balance and route, applies them.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from karma_dmapf.agent.wire import from_wire, to_wire
from karma_dmapf.engine import karma
from karma_dmapf.engine.planning import Planner
from karma_dmapf.engine.reservations import TrajectoryView
from karma_dmapf.engine.turn import Bid, Rules, Settled, bid_for, decide
from karma_dmapf.protocol import messages as m
from karma_dmapf.protocol.checks import Refusals
from karma_dmapf.protocol.messages import Envelope

#: (tick, planner, round): one negotiation
Key = tuple[int, int, int]


class Settlement(NamedTuple):
    """What a Decision asks of the partner: the Karma it moves, and the route to adopt if any."""

    transfers: tuple[karma.Transfer, ...]
    route: tuple[int, ...] | None  # the alternative of the Bid, when the partner gave way
    version: int  # the version that route gets


class PartnerSide:
    """Agent ``me`` as the other side of negotiations: bids given, settled when their Decision comes."""

    def __init__(self, me: int, view: TrajectoryView, planner: Planner, rules: Rules, streams,
                 refusals: Refusals, message: Callable[..., m.Message]) -> None:
        self.me = me
        self.view = view
        self.planner = planner
        self.rules = rules
        self.streams = streams
        self.refusals = refusals
        self._message = message  # numbers a message in the agent's sequence (the brain's)
        self._offers: dict[Key, tuple[m.Offer, Bid, tuple[int, ...]]] = {}
        self._settled: set[Key] = set()
        self._gave_way: dict[tuple[int, int], tuple[int, ...]] = {}  # (tick, planner) -> the route given up
        self._levies: set[Key] = set()  # the levies taken

    def _refuse(self, msg: m.Message, reason: str, detail: str) -> None:
        self.refusals.refuse(type(msg).__name__, msg.sender, reason, detail)

    def admits(self, msg: m.Offer, busy: bool) -> bool:
        """Whether to bid on ``msg`` (``busy``: this agent is in its own turn); refuses it if not."""
        if msg.sender not in self.view.trajectories:
            self._refuse(msg, "sender", f"agent {msg.sender} is not in this agent's view")
            return False
        if busy:
            self._refuse(msg, "busy", "an offer while this agent plans its own turn")
            return False
        key = (msg.tick, msg.sender, msg.round)
        if key in self._offers or key in self._settled:
            self._refuse(msg, "repeat", f"a second offer for round {msg.round}")
            return False
        return True

    def bid(self, msg: m.Offer, goal: int | None, idle: bool, balance: float) -> Envelope:
        """Δ_j and an alternative avoiding the planner's path, as the Bid to send back."""
        bid = bid_for(self.view, self.planner, self.me, goal, msg.sender, msg.actions, idle, balance)
        # the route this agent would give up (the simulator's shared view has changed by the decision)
        self._offers[(msg.tick, msg.sender, msg.round)] = (msg, bid, self.view.remaining(self.me))
        return msg.sender, self._message(m.Bid, to=msg.sender, round=msg.round, delta_j=to_wire(bid.delta_j),
                                         has_alternative=bid.alternative is not None,
                                         alternative=list(bid.alternative or ()), idle=bid.idle,
                                         balance=bid.balance)

    def decision(self, msg: m.Decision) -> Settlement | None:
        """Settle the negotiation from the Offer, this agent's Bid and the verdict, as the planner
        did; None when nothing is to change (no bid of ours, or a decision made without it)."""
        key = (msg.tick, msg.sender, msg.round)
        asked = self._offers.pop(key, None)
        if asked is None:
            self._refuse(msg, "decision", f"no bid of this agent in round {msg.round}")
            return None
        offer, bid, route = asked
        self._settled.add(key)
        if not msg.heard:
            return None  # the planner decided without this bid (it came too late): nothing changes
        settled = self._verdict(offer, bid, msg)
        transfers = settled.transfers
        if (settled.record.other_yields, settled.record.coin, settled.record.payment) != \
                (msg.other_yields, msg.coin, msg.payment):
            self._refuse(msg, "rule", f"{msg.other_yields}/{msg.coin}/{msg.payment} where the rule gives "
                         f"{settled.record.other_yields}/{settled.record.coin}/{settled.record.payment}")
            # give way if told to (safety first), but move no Karma the rule does not move
            transfers = () if settled.record.other_yields != msg.other_yields else transfers
        if msg.other_yields and bid.alternative is not None:
            self._gave_way.setdefault((msg.tick, msg.sender), route)
            return Settlement(transfers, bid.alternative, msg.version)
        return Settlement(transfers, None, 0)

    def _verdict(self, offer: m.Offer, bid: Bid, msg: m.Decision) -> Settled:
        """What the planner's decision must be: the rule applied to the Offer, this agent's Bid
        and the keyed coin (the reference mode's one generator is not drawn from twice: there the
        planner's coin is taken as it came)."""
        streams = self.streams
        if streams.mode == "reference":
            coin = msg.coin

            class _Told:  # the tossed coin, as the planner says it fell
                @staticmethod
                def coin(*_):
                    return _Fixed(coin)
            streams = _Told
        return decide(self.rules, streams, msg.tick, msg.sender, self.me, msg.round, from_wire(offer.delta_i),
                      offer.balance, bid, msg.version)

    def restore(self, msg: m.Restore) -> tuple[int, ...] | None:
        """The route this agent gave up to the planner, to take back; None (refused) if it gave none."""
        given_up = self._gave_way.pop((msg.tick, msg.sender), None)
        if given_up is None or tuple(msg.actions) != given_up:
            self._refuse(msg, "restore", f"agent {msg.sender} restores a route this agent did not give it")
            return None
        return given_up

    def levy(self, msg: m.Levy) -> tuple[karma.Transfer, ...]:
        """The Karma a broadcast levy moves for this agent (none if it settled it as a party)."""
        # the two parties settled the levy with their negotiation; everyone else does it now
        key = (msg.tick, msg.sender, msg.round)
        if not (self.rules.policy.uses_karma and self.rules.payment == "society"):
            self._refuse(msg, "levy", "a levy in a run without pay-to-society")
            return ()
        if key in self._levies:
            self._refuse(msg, "repeat", f"a second levy for round {msg.round}")
            return ()
        self._levies.add(key)
        if key not in self._settled and key not in self._offers:
            return (karma.Levy(msg.yielder, msg.delta),)
        return ()

    def tidy(self, tick: int) -> None:
        """Forget negotiations of ticks before ``tick`` once many have gathered."""
        # (their keys hold the tick: old ones are harmless, and forgotten in bulk)
        if len(self._settled) + len(self._offers) + len(self._gave_way) + len(self._levies) <= 256:
            return
        self._settled = {k for k in self._settled if k[0] >= tick}
        for old in [k for k in self._offers if k[0] < tick]:
            del self._offers[old]  # a planner that never decided (it stopped)
        self._gave_way = {k: v for k, v in self._gave_way.items() if k[0] >= tick}
        self._levies = {k for k in self._levies if k[0] >= tick}


class _Fixed:
    """A 'generator' whose one draw is a coin already tossed (see ``PartnerSide._verdict``)."""

    def __init__(self, value: bool | None) -> None:
        self.value = value

    def choice(self, options):
        return options[0] if self.value else options[1]
