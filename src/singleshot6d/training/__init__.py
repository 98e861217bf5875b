"""Training: the region loss, the LightningModule, the Trainer and its callbacks, logger set-up."""
