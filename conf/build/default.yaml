# Stage 1, model building (thesis chapter 4). Values filled in by the model-building issue.
enabled: true
