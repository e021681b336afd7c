"""How samples reach the learner: the learner's drop-oldest in-queue, the Redis queue and its env runner,
the versioned wire format (no pickle) and the runner spec external actors rebuild runners from."""
