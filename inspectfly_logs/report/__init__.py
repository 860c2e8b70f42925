"""What the user reads: the analysis report (`analysis`: its JSON, Markdown, text and
impacts table), the replay's (`replay`) and `inspectfly info`'s (`info`)."""
