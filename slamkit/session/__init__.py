"""The session layer: :class:`~slamkit.session.session.Session` (a recording and a resolved pipeline) behind every
command, :class:`~slamkit.session.run.Run` for frames fed one by one, and what a run gives back."""
