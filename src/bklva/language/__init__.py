"""Goals from language: text to a lifted goal formula, validated against the domain."""

from bklva.language.goal import GoalTranslation, GoalTranslator, translate_goal

__all__ = ["GoalTranslation", "GoalTranslator", "translate_goal"]
