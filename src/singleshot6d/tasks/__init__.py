"""The tasks behind ``python train.py`` (:mod:`.train`) and ``python eval.py`` (:mod:`.evaluate`)."""
