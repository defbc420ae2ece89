"""The learning core the vehicle and training share: the cost networks, the head adapter,
patches under the wheels and their pairing with what the wheels felt.  It imports only
``shared``; ``services`` (the learner on the vehicle) and ``training`` import it."""
