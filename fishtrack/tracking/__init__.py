"""Following one fish through video: the fish model, recognition, camera motion, appearance."""
