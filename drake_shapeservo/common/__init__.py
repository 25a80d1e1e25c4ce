"""What every layer may use: the error base, argument checks, the models
package, the estimate status that perception hands to control, and the
periodic immutable memory of the rate-driven systems (``memory``).

The bottom layer: it imports nothing else of the project.
"""
