"""The flight director's states (pure), one object per lifecycle state: shared context and
base behaviours (:mod:`.context`), the ground states (:mod:`.ground`), the streaming
states of a flight (:mod:`.flying`), the exits (:mod:`.exits`). The facade the runtime
calls is :class:`companion.service.flight.FlightDirector`; the lifecycle's states and
transitions are drawn in :mod:`companion.service.lifecycle`."""
