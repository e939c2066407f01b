"""Controller: sliding surface, RBFNN, adaptive laws, history stack and control laws."""
