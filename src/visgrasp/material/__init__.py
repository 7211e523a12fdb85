"""Material stage: classifier (MaterialClassifier), CAM/Grad-CAM maps, dense CRF and training.
Nothing heavy is imported here; torch and pydensecrf load when a classifier is built or run."""
