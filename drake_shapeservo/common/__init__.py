"""What every layer may use: the error base, argument checks, the models
package, and the estimate status that perception hands to control.

The bottom layer: it imports nothing else of the project.
"""
