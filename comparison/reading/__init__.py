"""Reading a study's results: cells and tables (`cells`), intervals and tests (`stats`), what the
numbers say (`findings`), the report (`report`: report.md, results.csv, plots) and two folders
compared (`diff`, `python -m comparison.reading.diff A B`). Above `comparison.running`, whose study
file and store it reads; nothing here runs an episode."""
