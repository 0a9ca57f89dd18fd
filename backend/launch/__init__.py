"""Process plumbing shared by the CLI and the app: child command lines, dying with the parent,
stopping children, reporting a run (``processes``), and the options both parse (``options``)."""
