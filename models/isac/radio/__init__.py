"""The radio side: the street-canyon scene, ray-traced channels, the dataset, F_loc's features."""
