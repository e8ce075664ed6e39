from vbcli.asr.normalise import Normalisation, normalise, number_words, ordinal_words


def test_case_punctuation_and_noise_tokens():
    assert normalise("Hello, World!  <unk> [noise] <sil> {breath} ++UM++ twenty-one") == "hello world twenty one"


def test_apostrophes_kept_inside_words_only():
    assert normalise("Don't say 'quoted' it's") == "don't say quoted it's"


def test_numbers_left_alone_unless_asked():
    assert normalise("3 cats") == "3 cats"
    assert normalise("3 cats", spell_numbers=True) == "three cats"


def test_number_spelling():
    assert number_words(0) == "zero"
    assert number_words(105) == "one hundred five"
    assert number_words(1_200) == "one thousand two hundred"
    assert number_words(2_000_017) == "two million seventeen"
    assert ordinal_words(21) == "twenty first"
    assert ordinal_words(40) == "fortieth"
    assert ordinal_words(12) == "twelfth"
    text = "1,200 apples, 3.5 pears, the 21st and 100th"
    assert normalise(text, True) == (
        "one thousand two hundred apples three point five pears the twenty first and one hundredth"
    )


def test_same_function_for_both_sides():
    norm = Normalisation(spell_numbers=True)
    assert norm("The 2 CATS.") == norm("the two cats") == "the two cats"
    assert norm.describe()["spell_numbers"] is True
