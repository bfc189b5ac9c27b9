"""`peduncle.names`: slugs, Unicode forms and how messages list a few of many things."""

import pytest

from peduncle.names import is_slug, listed, nfc, slugify, unicode_form


@pytest.mark.parametrize(
    ("items", "shown", "expected"),
    [
        ([], 3, ""),
        (["a"], 3, "a"),
        (["a", "b", "c"], 3, "a, b, c"),
        (["a", "b", "c", "d", "e"], 3, "a, b, c and 2 more"),
        (["a", "b"], 1, "a and 1 more"),
    ],
)
def test_listed_names_the_first_few_and_counts_the_rest(items, shown, expected):
    assert listed(items, shown) == expected


def test_listed_takes_a_separator():
    assert listed(["x, y", "z", "w"], 2, "; ") == "x, y; z and 1 more"


def test_slugify_gives_one_spelling_per_name():
    assert slugify("California Wonder") == slugify("california-wonder") == "california-wonder"
    assert is_slug("california-wonder") and not is_slug("California Wonder")


def test_nfc_makes_two_unicode_forms_one_name():
    assert nfc("cafe\u0301") == nfc("caf\u00e9") == "caf\u00e9"


def test_unicode_form_says_how_a_name_spells_its_accents():
    assert unicode_form("caf\u00e9") == "NFC" and unicode_form("cafe\u0301") == "NFD"
    assert unicode_form("plain") == "NFC"
