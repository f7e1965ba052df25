"""Analysis of results folders, apart from training: statistics (`stats`), summaries of
agents (`summaries`), the paper's claims (`claims`), the reports and figures of every kind
of sweep (`report`) and markdown tables of finished maze sweeps (`tables`). They read
results folders through `results` (the files and the `agents.npz` fields) and import nothing
that trains."""
