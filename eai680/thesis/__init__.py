"""The thesis-specific part: Chapter 4 figure data, measures of the runs, the comparison table, strip charts."""
