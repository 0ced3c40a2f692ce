"""The session layer: ``Session`` (a recording and a resolved pipeline) behind every
command, ``Run`` for frames fed one by one, and what a run gives back."""
