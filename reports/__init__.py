"""vico.reports: trajectory metrics, result files and HTML reports."""
