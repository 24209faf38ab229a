"""The radio side: the street-canyon scene, ray-traced channels, the dataset and F_loc's input features."""
