"""The two peduncle detectors: MiniInception (a small fully convolutional CNN, PyTorch) and
PFH-SVM (an RBF support vector machine on HSV + FPFH point features, scikit-learn), their training
engine, and the naming/loading of their stored artefacts."""
