//! Outcome classes: which error messages count as the same outcome, for the corpus's novelty test.

/// An outcome class: the message with the text between its first and last quote (``` ` ``` or `"`) dropped
/// and digit runs blanked, and what follows ` found ` dropped, so `line 3` and `line 4`, or two different bad tokens, are one class.
pub(crate) fn class(message: &str) -> String {
    let is_quote = |c: char| c == '`' || c == '"';
    let mut kept = match (message.find(is_quote), message.rfind(is_quote)) {
        // After the last quote, a few words only: a message may end in a printed JSON value.
        (Some(a), Some(b)) if a < b => {
            let tail: Vec<&str> = message[b..]
                .split(|c: char| !c.is_alphabetic())
                .filter(|w| w.len() >= 3 && w.len() <= 12)
                .take(4)
                .collect();
            format!("{}`{}", &message[..a + 1], tail.join(" "))
        }
        _ => message.to_string(),
    };
    // "..., found VALUE" quotes the input's JSON value unquoted.
    if let Some(at) = kept.find(" found ") {
        kept.truncate(at + " found".len());
    }
    let mut out = String::new();
    for c in kept.chars().take(160) {
        if c.is_ascii_digit() {
            if !out.ends_with('#') {
                out.push('#');
            }
        } else {
            out.push(c);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outcome_classes_ignore_numbers_and_quoted_text() {
        assert_eq!(class("line 3: vertex coordinate `x` is not a number"), "line #: vertex coordinate ``not number");
        assert_eq!(
            class("line 44: vertex coordinate `y``z` is not a number"),
            class("line 4: vertex coordinate `x` is not a number")
        );
    }
}
