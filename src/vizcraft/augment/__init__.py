"""augment: extend pose-annotated training sets by reshaping and reposing people (thesis 4.7)."""
