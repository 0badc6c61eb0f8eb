"""The mission's behaviour: the state machine, the return-energy estimate, alarm patterns."""
